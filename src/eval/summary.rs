//! Records → [`Summary`]: the protocol scores per class (frames of all tracklets pooled), the
//! best-proposal upper bound, throughput, and difficulty breakdowns. A pure function of the
//! records and the run's description, so a remote client reproduces it exactly.

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};

use super::lost::{LostDetection, LostEpisodes, lost_detection, lost_episodes};
use super::metrics;
use super::record::FrameRecord;
use crate::kitti::{ClassFilter, ObjectClass};

/// What the records alone do not say about a run.
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// Which classes are reported (`All` adds the four SOT classes and their pool).
    pub class: ClassFilter,
    /// The full command line that produced the records.
    pub command: String,
    pub data_fingerprint: String,
    pub config: EvalConfig,
}

/// The settings that change the numbers, as recorded in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    pub split: String,
    pub class: String,
    /// CLI spelling (`exhaustive`, `kalman`, `particle`, `rpn`).
    pub search: String,
    /// CLI spelling (`chamfer`, `siamese`); absent in summaries written before it existed.
    #[serde(default)]
    pub scorer: String,
    pub candidates: usize,
    /// CLI spelling (`all`, `previous`, `first`, `first-and-previous`).
    pub aggregation: String,
    pub oracle: bool,
    pub seed: u64,
    pub apply_rect: bool,
    pub best_proposal: bool,
    /// Lost detection and re-acquisition; absent when the run judged no step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost: Option<LostRunConfig>,
}

/// How a run judged its steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LostRunConfig {
    /// CLI spelling of the re-acquisition mode (`off`, `tiles`, `scan`).
    pub reacquire: String,
    /// `[lost]` on_target_iou: the IoU from which a frame counts as on target.
    pub on_target_iou: f64,
    /// The classes that had a calibration (the others' confidence is null).
    pub calibrated: Vec<String>,
    /// sha256 of `[lost]` and the calibration file (the experiment's saved runs are reused only
    /// while they are the same).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fingerprint: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Per class in the order papers report them (Car, Pedestrian, Van, Cyclist), then `All`.
    pub classes: ClassTable,
    /// Frames per second of tracker time over every reported frame; `None` without timing.
    pub fps: Option<f64>,
    pub command: String,
    pub data_fingerprint: String,
    pub config: EvalConfig,
}

/// The scores of one class (or of the `All` pool).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassSummary {
    /// Success AUC in percent; `None` when the class has no frames.
    pub success: Option<f64>,
    /// Precision AUC in percent; `None` when the class has no frames.
    pub precision: Option<f64>,
    pub frames: usize,
    pub tracklets: usize,
    /// Frames where the tracker failed and the last good box was kept.
    pub failed_frames: usize,
    pub fps: Option<f64>,
    /// The scores of the best candidate of every frame (present when requested).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_proposal: Option<Scores>,
    /// The 21 curve values behind `success` / `precision` (thresholds `linspace(0, 1, 21)` and
    /// `linspace(0, 2, 21)`), for plots.
    pub success_curve: Option<Vec<f64>>,
    pub precision_curve: Option<Vec<f64>>,
    /// Ground-truth range from the sensor: 0–20, 20–40, 40+ m.
    pub by_distance: Vec<Bucket>,
    /// Points inside the ground-truth box: 0, 1–49, 50–199, 200–999, 1000+.
    pub by_points: Vec<Bucket>,
    /// KITTI occlusion level 0, 1, 2, 3 (other values, if any, in a last `other` bucket).
    pub by_occlusion: Vec<Bucket>,
    /// The confidence against the truth (when the class had a calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost_detection: Option<LostDetection>,
    /// The LOST flags and episodes (when the class had a calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost: Option<LostEpisodes>,
    /// The same tracker without re-acquisition, on the same frames (when the run had it on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub without_reacquisition: Option<Scores>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    pub success: Option<f64>,
    pub precision: Option<f64>,
}

/// The scores of the frames of one difficulty bucket.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bucket {
    pub bucket: String,
    pub frames: usize,
    pub success: Option<f64>,
    pub precision: Option<f64>,
}

/// Named class summaries in a fixed order, serialised as a JSON object.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ClassTable(pub Vec<(String, ClassSummary)>);

impl ClassTable {
    pub fn get(&self, name: &str) -> Option<&ClassSummary> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, s)| s)
    }
}

/// Name of the pooled row of `--class All`.
pub const POOLED: &str = "All";

const DISTANCE_EDGES: [f64; 2] = [20.0, 40.0];
const DISTANCE_NAMES: [&str; 3] = ["0-20m", "20-40m", "40m+"];
const POINT_EDGES: [usize; 4] = [1, 50, 200, 1000];
const POINT_NAMES: [&str; 5] = ["0", "1-49", "50-199", "200-999", "1000+"];
const OCCLUSION_NAMES: [&str; 4] = ["0", "1", "2", "3"];
const OCCLUSION_OTHER: &str = "other";

/// Summarises `records` as `info` describes the run.
pub fn summarise(records: &[FrameRecord], info: &RunInfo) -> Summary {
    let classes = info.class.classes();
    let mut table = Vec::new();
    for class in report_order(&classes) {
        let of_class: Vec<&FrameRecord> = records.iter().filter(|r| r.class == class).collect();
        table.push((
            class.as_str().to_string(),
            class_summary(&of_class, &info.config),
        ));
    }
    let reported: Vec<&FrameRecord> = records
        .iter()
        .filter(|r| classes.contains(&r.class))
        .collect();
    if matches!(info.class, ClassFilter::All) {
        table.push((POOLED.to_string(), class_summary(&reported, &info.config)));
    }
    Summary {
        classes: ClassTable(table),
        fps: fps(&reported),
        command: info.command.clone(),
        data_fingerprint: info.data_fingerprint.clone(),
        config: info.config.clone(),
    }
}

/// Adds the Success / Precision of `plain` (the same run without re-acquisition) to each class
/// of `summary`.
pub fn add_without_reacquisition(summary: &mut Summary, plain: &[FrameRecord], info: &RunInfo) {
    let other = summarise(plain, info);
    for (name, class) in &mut summary.classes.0 {
        class.without_reacquisition = other.classes.get(name).map(|o| Scores {
            success: o.success,
            precision: o.precision,
        });
    }
}

/// The papers' order (Car, Pedestrian, Van, Cyclist) for the SOT classes, others after.
fn report_order(classes: &[ObjectClass]) -> Vec<ObjectClass> {
    let mut ordered: Vec<ObjectClass> = ObjectClass::SOT
        .iter()
        .copied()
        .filter(|c| classes.contains(c))
        .collect();
    ordered.extend(classes.iter().filter(|c| !ObjectClass::SOT.contains(c)));
    ordered
}

fn class_summary(records: &[&FrameRecord], config: &EvalConfig) -> ClassSummary {
    let with_best_proposal = config.best_proposal;
    let overlaps: Vec<f64> = records.iter().map(|r| r.iou3d).collect();
    let distances: Vec<f64> = records.iter().map(|r| r.distance).collect();
    let tracklets: BTreeSet<(u32, i64)> = records.iter().map(|r| (r.scene, r.track_id)).collect();
    let best_proposal = with_best_proposal.then(|| {
        let best: Vec<_> = records
            .iter()
            .filter_map(|r| r.best_proposal.as_ref())
            .collect();
        Scores {
            success: metrics::success(&best.iter().map(|b| b.iou3d).collect::<Vec<_>>()),
            precision: metrics::precision(&best.iter().map(|b| b.distance).collect::<Vec<_>>()),
        }
    });
    ClassSummary {
        success: metrics::success(&overlaps),
        precision: metrics::precision(&distances),
        frames: records.len(),
        tracklets: tracklets.len(),
        failed_frames: records.iter().filter(|r| r.error.is_some()).count(),
        fps: fps(records),
        best_proposal,
        success_curve: metrics::success_curve(&overlaps).map(|c| c.values),
        precision_curve: metrics::precision_curve(&distances).map(|c| c.values),
        by_distance: buckets(records, &DISTANCE_NAMES, |r| {
            DISTANCE_EDGES.iter().filter(|&&e| r.range >= e).count()
        }),
        by_points: buckets(records, &POINT_NAMES, |r| {
            POINT_EDGES.iter().filter(|&&e| r.num_points >= e).count()
        }),
        by_occlusion: occlusion_buckets(records),
        lost_detection: config
            .lost
            .as_ref()
            .and_then(|l| lost_detection(records, l.on_target_iou)),
        lost: config
            .lost
            .as_ref()
            .filter(|_| records.iter().any(|r| r.confidence.is_some()))
            .map(|l| lost_episodes(records, l.on_target_iou)),
        without_reacquisition: None,
    }
}

/// Splits `records` by `index` (into `names`) and scores each part.
fn buckets(
    records: &[&FrameRecord],
    names: &[&str],
    index: impl Fn(&FrameRecord) -> usize,
) -> Vec<Bucket> {
    names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let part: Vec<&FrameRecord> =
                records.iter().copied().filter(|r| index(r) == i).collect();
            bucket(name, &part)
        })
        .collect()
}

fn occlusion_buckets(records: &[&FrameRecord]) -> Vec<Bucket> {
    let level = |r: &FrameRecord| usize::try_from(r.occluded).unwrap_or(usize::MAX);
    let mut out = buckets(records, &OCCLUSION_NAMES, |r| {
        level(r).min(OCCLUSION_NAMES.len())
    });
    let other: Vec<&FrameRecord> = records
        .iter()
        .copied()
        .filter(|r| level(r) >= OCCLUSION_NAMES.len())
        .collect();
    if !other.is_empty() {
        out.push(bucket(OCCLUSION_OTHER, &other));
    }
    out
}

fn bucket(name: &str, records: &[&FrameRecord]) -> Bucket {
    let overlaps: Vec<f64> = records.iter().map(|r| r.iou3d).collect();
    let distances: Vec<f64> = records.iter().map(|r| r.distance).collect();
    Bucket {
        bucket: name.to_string(),
        frames: records.len(),
        success: metrics::success(&overlaps),
        precision: metrics::precision(&distances),
    }
}

fn fps(records: &[&FrameRecord]) -> Option<f64> {
    let seconds: f64 = records.iter().map(|r| r.latency_ms).sum::<f64>() / 1000.0;
    (seconds > 0.0 && !records.is_empty()).then(|| records.len() as f64 / seconds)
}

impl Serialize for ClassTable {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (name, summary) in &self.0 {
            map.serialize_entry(name, summary)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for ClassTable {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = ClassTable;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a map from class name to class summary")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<ClassTable, A::Error> {
                let mut entries = Vec::new();
                while let Some(entry) = map.next_entry::<String, ClassSummary>()? {
                    entries.push(entry);
                }
                Ok(ClassTable(entries))
            }
        }
        deserializer.deserialize_map(Visitor)
    }
}
