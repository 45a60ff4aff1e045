//! Records → summary → files: pooling, first frames, difficulty buckets, and the JSON schema
//! read back with serde_json.

use bevtrack::eval::metrics;
use bevtrack::eval::report::{self, read_frames};
use bevtrack::eval::{BestProposal, EvalConfig, FrameRecord, RunInfo, summarise};
use bevtrack::geometry::Box3;
use bevtrack::kitti::{ClassFilter, ObjectClass};
use serde_json::Value;

fn gt_box() -> Box3 {
    Box3::new([10.0, 2.0, -0.9], [4.0, 1.8, 1.6], 0.3)
}

/// A record whose prediction is the ground truth moved `dx` along its heading.
fn record(class: ObjectClass, scene: u32, track_id: i64, frame: u32, dx: f64) -> FrameRecord {
    let gt = gt_box();
    let pred = gt.offset(dx, 0.0, 0.0, 0.0);
    FrameRecord {
        scene,
        track_id,
        class,
        frame,
        gt: gt.to_array(),
        pred: pred.to_array(),
        iou3d: bevtrack::geometry::iou3d(&pred, &gt),
        distance: pred.center_distance(&gt),
        score: (frame > 0).then_some(-0.25),
        candidates: if frame > 0 { 147 } else { 0 },
        latency_ms: 2.0,
        best_proposal: Some(BestProposal::single(
            &gt.offset(dx / 2.0, 0.0, 0.0, 0.0),
            &gt,
        )),
        top_candidates: None,
        num_points: 120 * frame as usize,
        occluded: (frame % 4) as i32,
        range: 15.0 + 10.0 * frame as f64,
        error: None,
        confidence: None,
        state: Default::default(),
        features: None,
    }
}

fn info(class: ClassFilter, best_proposal: bool) -> RunInfo {
    RunInfo {
        class,
        command: "bevtrack eval --data d --out o".into(),
        data_fingerprint: "abc123".into(),
        config: EvalConfig {
            split: "test".into(),
            class: class.to_string(),
            search: "kalman".into(),
            scorer: "chamfer".into(),
            candidates: 147,
            aggregation: "all".into(),
            oracle: false,
            seed: 7,
            apply_rect: true,
            best_proposal,
            lost: None,
        },
    }
}

#[test]
fn frames_are_pooled_across_tracklets_and_first_frames_count() {
    // Tracklet A: its ground-truth first frame only (IoU 1). Tracklet B: first frame plus 8
    // frames far off (IoU 0). Pooled: 2 of 10 frames at IoU 1 — a per-tracklet mean would give
    // (100 + mean of B) / 2 instead.
    let mut records = vec![record(ObjectClass::Car, 19, 1, 0, 0.0)];
    records.push(record(ObjectClass::Car, 19, 2, 0, 0.0));
    for f in 1..=8 {
        records.push(record(ObjectClass::Car, 19, 2, f, 10.0));
    }
    let s = summarise(&records, &info(ClassFilter::Only(ObjectClass::Car), false));
    let car = s.classes.get("Car").unwrap();
    assert_eq!(car.frames, 10);
    assert_eq!(car.tracklets, 2);
    let overlaps: Vec<f64> = records.iter().map(|r| r.iou3d).collect();
    assert!(overlaps[..2].iter().all(|&v| v > 1.0 - 1e-9));
    assert!(overlaps[2..].iter().all(|&v| v == 0.0));
    assert_eq!(car.success, metrics::success(&overlaps));
    // 21 points: 0.05 × (1 + 0.2) / 2 + 0.95 × 0.2 = 0.22 → 22, or 21.5 when the computed IoU of
    // a box with itself rounds to just under 1 and misses the t = 1 threshold.
    let s = car.success.unwrap();
    assert!((s - 22.0).abs() < 1e-9 || (s - 21.5).abs() < 1e-9, "{s}");
    let per_tracklet_mean = (100.0 + metrics::success(&overlaps[1..]).unwrap()) / 2.0;
    assert!((car.success.unwrap() - per_tracklet_mean).abs() > 10.0);
    // Dropping the first frames would leave only IoU-0 frames (2.5).
    assert!(car.success.unwrap() > 2.5 + 10.0);
}

#[test]
fn all_reports_the_four_classes_in_paper_order_plus_the_pool() {
    let records = vec![
        record(ObjectClass::Car, 19, 1, 0, 0.0),
        record(ObjectClass::Car, 19, 1, 1, 1.0),
        record(ObjectClass::Pedestrian, 19, 3, 0, 0.0),
        record(ObjectClass::Pedestrian, 19, 3, 1, 0.2),
    ];
    let s = summarise(&records, &info(ClassFilter::All, true));
    let names: Vec<&str> = s.classes.0.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["Car", "Pedestrian", "Van", "Cyclist", "All"]);
    let all = s.classes.get("All").unwrap();
    assert_eq!(all.frames, 4);
    assert_eq!(all.tracklets, 2);
    let van = s.classes.get("Van").unwrap();
    assert_eq!((van.frames, van.success, van.precision), (0, None, None));
    let pooled: Vec<f64> = records.iter().map(|r| r.iou3d).collect();
    assert_eq!(all.success, metrics::success(&pooled));
    let best: Vec<f64> = records
        .iter()
        .map(|r| r.best_proposal.as_ref().unwrap().distance)
        .collect();
    assert_eq!(
        all.best_proposal.as_ref().unwrap().precision,
        metrics::precision(&best)
    );
    // 4 frames at 2 ms each.
    assert!((s.fps.unwrap() - 500.0).abs() < 1e-9);
}

#[test]
fn difficulty_buckets_partition_the_frames() {
    let records: Vec<FrameRecord> = (0..12)
        .map(|f| record(ObjectClass::Car, 20, 4, f, 0.1 * f as f64))
        .collect();
    let s = summarise(&records, &info(ClassFilter::Only(ObjectClass::Car), false));
    let car = s.classes.get("Car").unwrap();
    let names = |b: &[bevtrack::eval::summary::Bucket]| {
        b.iter()
            .map(|b| (b.bucket.clone(), b.frames))
            .collect::<Vec<_>>()
    };
    // range 15 + 10 f: f = 0 → 15 (0–20), f = 1 → 25 (20–40), 2 → 35, 3.. → 40+.
    assert_eq!(
        names(&car.by_distance),
        [
            ("0-20m".to_string(), 1),
            ("20-40m".to_string(), 2),
            ("40m+".to_string(), 9)
        ]
    );
    // points 120 f: 0 | (none in 1–49) | 120 | 240..960 (f 2..8) | 1080.. (f 9..11).
    assert_eq!(
        names(&car.by_points),
        [
            ("0".to_string(), 1),
            ("1-49".to_string(), 0),
            ("50-199".to_string(), 1),
            ("200-999".to_string(), 7),
            ("1000+".to_string(), 3)
        ]
    );
    let occ: Vec<usize> = car.by_occlusion.iter().map(|b| b.frames).collect();
    assert_eq!(occ, [3, 3, 3, 3]);
    let empty = &car.by_points[1];
    assert_eq!((empty.success, empty.precision), (None, None));
    let near = &car.by_distance[0];
    // The only 0–20 m frame is the first one (IoU ≈ 1: 97.5 if rounding leaves it just under 1).
    assert!(near.success.unwrap() >= 97.5 - 1e-9, "{near:?}");
}

#[test]
fn written_files_parse_back_with_every_field() {
    let dir = tempfile::tempdir().unwrap();
    let mut records = vec![
        record(ObjectClass::Car, 19, 1, 0, 0.0),
        record(ObjectClass::Car, 19, 1, 1, 0.3),
        record(ObjectClass::Cyclist, 20, 5, 0, 0.0),
        record(ObjectClass::Cyclist, 20, 5, 1, 0.7),
    ];
    records[3].error = Some("tracker: NaN scores".into());
    let s = summarise(&records, &info(ClassFilter::All, true));
    report::write_all(dir.path(), &records, &s).unwrap();

    // frames.jsonl: one object per record, every field, and the records come back unchanged.
    let text = std::fs::read_to_string(dir.path().join("frames.jsonl")).unwrap();
    assert_eq!(text.lines().count(), records.len());
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        for key in [
            "scene",
            "track_id",
            "class",
            "frame",
            "gt",
            "pred",
            "iou3d",
            "distance",
            "score",
            "candidates",
            "latency_ms",
            "best_proposal",
            "num_points",
            "occluded",
            "range",
            "error",
        ] {
            assert!(v.get(key).is_some(), "frames.jsonl lacks {key}: {line}");
        }
        assert_eq!(v["gt"].as_array().unwrap().len(), 7);
        assert_eq!(v["pred"].as_array().unwrap().len(), 7);
        for key in ["box", "iou3d", "distance"] {
            assert!(
                v["best_proposal"].get(key).is_some(),
                "best_proposal lacks {key}"
            );
        }
    }
    let back = read_frames(&dir.path().join("frames.jsonl")).unwrap();
    assert_eq!(back, records);
    assert_eq!(summarise(&back, &info(ClassFilter::All, true)), s);

    // summary.json: the documented schema.
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    for key in ["classes", "fps", "command", "data_fingerprint", "config"] {
        assert!(v.get(key).is_some(), "summary.json lacks {key}");
    }
    for key in [
        "search",
        "candidates",
        "aggregation",
        "oracle",
        "seed",
        "apply_rect",
    ] {
        assert!(v["config"].get(key).is_some(), "config lacks {key}");
    }
    let classes = v["classes"].as_object().unwrap();
    for name in ["Car", "Van", "Pedestrian", "Cyclist", "All"] {
        let c = &classes[name];
        for key in [
            "success",
            "precision",
            "frames",
            "tracklets",
            "best_proposal",
            "by_distance",
            "by_points",
            "by_occlusion",
        ] {
            assert!(c.get(key).is_some(), "classes.{name} lacks {key}");
        }
        assert!(c["best_proposal"].get("success").is_some());
        assert!(c["best_proposal"].get("precision").is_some());
    }
    assert_eq!(classes["Cyclist"]["failed_frames"], 1);
    assert_eq!(classes["All"]["frames"], 4);
    // From the text, not the `Value`: serde_json's `Value` map would sort the class names.
    let parsed: bevtrack::eval::Summary =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(parsed, s);

    // The markdown names every class row, and both plots are SVG with a legend per class.
    let md = std::fs::read_to_string(dir.path().join("summary.md")).unwrap();
    for name in ["| Car |", "| Cyclist |", "| All |", "## Car by range"] {
        assert!(md.contains(name), "summary.md lacks {name}");
    }
    for plot in ["success.svg", "precision.svg"] {
        let svg = std::fs::read_to_string(dir.path().join(plot)).unwrap();
        assert!(svg.starts_with("<svg"), "{plot}");
        assert!(svg.contains("Car (AUC"), "{plot} has no Car legend");
        assert!(svg.contains("All (AUC"), "{plot} has no All legend");
    }
}

#[test]
fn best_proposal_is_left_out_unless_requested() {
    let records = vec![record(ObjectClass::Car, 19, 1, 0, 0.0)];
    let s = summarise(&records, &info(ClassFilter::Only(ObjectClass::Car), false));
    let v = serde_json::to_value(&s).unwrap();
    assert!(v["classes"]["Car"].get("best_proposal").is_none());
    let mut r = records[0].clone();
    r.best_proposal = None;
    let line = serde_json::to_value(&r).unwrap();
    assert!(line.get("best_proposal").is_none());
}

#[test]
fn best_proposal_is_the_candidate_of_highest_iou() {
    let gt = gt_box();
    let candidates = [
        gt.offset(1.0, 0.0, 0.0, 0.0),
        gt.offset(0.2, 0.1, 0.0, 0.0),
        gt.offset(-0.5, 0.0, 0.0, 0.0),
        gt.offset(0.2, 0.1, 0.0, 0.0),
    ];
    let best = BestProposal::among(&candidates, &gt).unwrap();
    assert_eq!(best.bbox, candidates[1].to_array());
    assert!((best.distance - (0.2f64.hypot(0.1))).abs() < 1e-12);
    assert!(BestProposal::among(&[], &gt).is_none());
}
