//! The KITTI readers against the real files in ../shared/data (21 tracking label_02 + calib
//! files, 3 HDL-64E scans). Every test skips cleanly where that folder is absent, as in users'
//! clones.

use std::path::PathBuf;

use bevtrack::geometry::wrap_angle;
use bevtrack::kitti::{
    Calib, ClassFilter, Dataset, ObjectClass, read_detection_label_file, read_velodyne,
};

fn shared_data(sub: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(sub);
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("skipped: {} is absent", p.display());
        None
    }
}

#[test]
fn tracking_labels_give_the_protocols_sot_counts() {
    let Some(root) = shared_data("kitti-tracking-labels") else {
        return;
    };
    let ds = Dataset::open(&root, true).expect("opens");
    assert_eq!(ds.scenes(), (0..=20).collect::<Vec<u32>>().as_slice());
    let test: Vec<u32> = vec![19, 20];
    let train: Vec<u32> = (0..=16).collect();
    // Frames / tracklets of the SOT splits (docs/protocol.md#kitti-frame-and-tracklet-counts).
    let expect = [
        (ObjectClass::Car, 6424, 120, 19522, 441),
        (ObjectClass::Pedestrian, 6088, 62, 4600, 96),
        (ObjectClass::Van, 1248, 16, 1994, 38),
        (ObjectClass::Cyclist, 308, 8, 1529, 27),
    ];
    for (class, test_frames, test_tracks, train_frames, train_tracks) in expect {
        let t = ds
            .tracklets(&test, ClassFilter::Only(class))
            .expect("test tracklets");
        let frames: usize = t.iter().map(|t| t.frames.len()).sum();
        assert_eq!(
            (frames, t.len()),
            (test_frames, test_tracks),
            "{class} test"
        );
        let t = ds
            .tracklets(&train, ClassFilter::Only(class))
            .expect("train tracklets");
        let frames: usize = t.iter().map(|t| t.frames.len()).sum();
        assert_eq!(
            (frames, t.len()),
            (train_frames, train_tracks),
            "{class} train"
        );
    }
    let all = ds.tracklets(&test, ClassFilter::All).expect("all");
    assert_eq!(all.len(), 120 + 62 + 16 + 8);
    for t in &all {
        assert!(
            t.frames.windows(2).all(|w| w[0].frame < w[1].frame),
            "sorted by frame"
        );
        // Box size is constant within a real track.
        assert!(
            t.frames
                .iter()
                .all(|f| f.bbox.l == t.frames[0].bbox.l && f.bbox.h == t.frames[0].bbox.h)
        );
    }
}

#[test]
fn real_label_rows_rewrite_byte_identically() {
    let Some(root) = shared_data("kitti-tracking-labels") else {
        return;
    };
    for scene in 0..=20u32 {
        let path = root.join(format!("training/label_02/{scene:04}.txt"));
        let text = std::fs::read_to_string(&path).expect("read");
        let rows = bevtrack::kitti::read_label_file(&path).expect("parse");
        let rewritten: Vec<String> = rows.iter().map(|r| r.to_line()).collect();
        let original: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(rewritten.len(), original.len());
        for (a, b) in rewritten.iter().zip(original.iter()) {
            assert_eq!(a, b.trim_end(), "{}", path.display());
        }
    }
}

#[test]
fn real_calibs_parse_and_round_trip_boxes() {
    let Some(root) = shared_data("kitti-tracking-labels") else {
        return;
    };
    let ds = Dataset::open(&root, true).expect("opens");
    for scene in ds.scenes() {
        let calib = ds.calib(*scene).expect("calib parses");
        for row in ds
            .labels(*scene)
            .expect("labels")
            .iter()
            .filter(|r| r.class == ObjectClass::Car)
            .take(50)
        {
            for rect in [true, false] {
                let b = calib.label_to_box(row, rect);
                let (xyz, ry) = calib.box_to_label_pose(&b, rect);
                let err = ((xyz[0] - row.x).powi(2)
                    + (xyz[1] - row.y).powi(2)
                    + (xyz[2] - row.z).powi(2))
                .sqrt();
                assert!(err < 1e-3, "scene {scene}: round trip {err} m");
                assert!(wrap_angle(ry - row.rotation_y).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn real_scans_read_and_labelled_cars_hold_points() {
    let Some(root) = shared_data("kitti-object-samples") else {
        return;
    };
    let expected_points = [115_384usize, 120_268, 126_891];
    for (i, expected) in expected_points.iter().enumerate() {
        let cloud =
            read_velodyne(&root.join(format!("training/velodyne/{i:06}.bin"))).expect("scan");
        assert_eq!(cloud.len(), *expected);
        let max_range = cloud
            .points
            .iter()
            .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .fold(0.0f32, f32::max);
        assert!(max_range <= 80.0, "KITTI cut at 80 m, saw {max_range}");
        let calib = Calib::read(&root.join(format!("training/calib/{i:06}.txt"))).expect("calib");
        let labels = read_detection_label_file(&root.join(format!("training/label_2/{i:06}.txt")))
            .expect("labels");
        assert!(!labels.is_empty());
        // Scan 1 has a car at ~58 m and scan 0 a pedestrian at 8.9 m (377 points,
        // docs/simulator.md#points-on-real-objects).
        for row in labels.iter().filter(|r| r.class == ObjectClass::Pedestrian) {
            let b = calib.label_to_box(row, true);
            let n = cloud.count_in(&b);
            assert!(
                (250..=500).contains(&n),
                "pedestrian at {:.1} m has {n} points",
                b.x
            );
        }
    }
}
