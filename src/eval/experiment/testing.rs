//! Fixtures shared by the experiment's unit tests.

use std::path::Path;

use super::run::ExperimentContext;
use super::store::GraphShas;
use crate::eval::record::FrameRecord;
use crate::eval::summary::EvalConfig;
use crate::kitti::ObjectClass;
use crate::learned::models::GRAPH_NAMES;

pub fn context(out: &Path) -> ExperimentContext {
    ExperimentContext {
        out: out.to_path_buf(),
        base: EvalConfig {
            split: "test".into(),
            class: String::new(),
            search: String::new(),
            scorer: String::new(),
            candidates: 0,
            aggregation: String::new(),
            oracle: false,
            seed: 0,
            apply_rect: true,
            best_proposal: true,
            lost: None,
        },
        data_fingerprint: "d".into(),
        settings_sha256: "s".into(),
        models: shas("a"),
        ablation: None,
        command: String::new(),
        subset: Vec::new(),
        threads: 1,
        cores: 2,
        max_frames: None,
        latency_saved: false,
        lost: Default::default(),
    }
}

pub fn shas(tag: &str) -> GraphShas {
    GraphShas(
        GRAPH_NAMES
            .iter()
            .map(|g| (g.to_string(), format!("{tag}-{g}")))
            .collect(),
    )
}

pub fn record(candidates: usize, latency_ms: f64) -> FrameRecord {
    let b = crate::geometry::Box3::new([0.0; 3], [1.0; 3], 0.0);
    FrameRecord {
        scene: 0,
        track_id: 0,
        class: ObjectClass::Car,
        frame: 0,
        gt: b.to_array(),
        pred: b.to_array(),
        iou3d: 1.0,
        distance: 0.0,
        score: None,
        candidates,
        latency_ms,
        best_proposal: None,
        top_candidates: None,
        num_points: 0,
        occluded: 0,
        range: 0.0,
        error: None,
        confidence: None,
        state: Default::default(),
        features: None,
    }
}
