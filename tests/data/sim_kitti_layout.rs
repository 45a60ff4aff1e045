//! `simulate --preset kitti-layout` (docs/simulator.md#kitti-layout) against the real labels in
//! ../shared: the replayed test split has exactly the SOT tracklets and frames of KITTI's
//! (counted by the evaluator's own tracklet extraction), every frame has a scan, and labelled
//! boxes hold points. Skips cleanly where ../shared is absent. The sensor is coarsened (fewer
//! firings per laser) to keep the test quick; the layout does not depend on it.

use std::path::PathBuf;

use bevtrack::config::Config;
use bevtrack::kitti::{ClassFilter, Dataset, ObjectClass, layout, read_label_file, read_velodyne};
use bevtrack::sim::replay::simulate_kitti_layout;
use bevtrack::sim::{Preset, SimOptions};

fn shared_labels() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-tracking-labels");
    if p.join("training/label_02/0019.txt").is_file() {
        Some(p)
    } else {
        eprintln!("skipped: {} is absent", p.display());
        None
    }
}

#[test]
fn kitti_layout_replays_the_published_test_split_counts() {
    let Some(labels) = shared_labels() else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("kl");
    let mut opts = SimOptions::new(Preset::KittiLayout);
    opts.fixed_scenes = Config::load(None).expect("config").splits.test;
    opts.sensor.firings_per_laser = 180;
    let report = simulate_kitti_layout(&opts, &labels, &out, false).expect("kitti-layout");
    assert_eq!(report.sequences, 2);
    let ds = Dataset::open(&out, true).expect("opens");
    assert_eq!(ds.scenes(), &[19, 20]);
    // The published KITTI SOT test split (docs/protocol.md#kitti-frame-and-tracklet-counts).
    for (class, frames, tracklets) in [
        (ObjectClass::Car, 6424, 120),
        (ObjectClass::Pedestrian, 6088, 62),
        (ObjectClass::Van, 1248, 16),
        (ObjectClass::Cyclist, 308, 8),
    ] {
        let t = ds
            .tracklets(&[19, 20], ClassFilter::Only(class))
            .expect("tracklets");
        let n: usize = t.iter().map(|t| t.frames.len()).sum();
        assert_eq!((n, t.len()), (frames, tracklets), "{class}");
    }
    for scene in [19u32, 20] {
        // The labels are KITTI's rows, unchanged.
        let real = read_label_file(&labels.join(format!("training/label_02/{scene:04}.txt")))
            .expect("real labels");
        let written = read_label_file(&layout::label_path(&out, scene)).expect("written");
        assert_eq!(real, written, "scene {scene}");
        let frames = real.iter().map(|r| r.frame).max().expect("rows") + 1;
        for f in [0, frames / 2, frames - 1] {
            assert!(
                layout::velodyne_path(&out, scene, f).is_file(),
                "frame {f} of {scene}"
            );
        }
        assert!(!layout::velodyne_path(&out, scene, frames).exists());
        // Fully visible near cars, rendered at their label poses, return points.
        let calib = ds.calib(scene).expect("calib");
        let near_cars = real.iter().filter(|r| {
            r.class == ObjectClass::Car && r.occluded == 0 && r.truncated == 0.0 && r.z < 20.0
        });
        for r in near_cars.take(10) {
            let cloud = read_velodyne(&layout::velodyne_path(&out, scene, r.frame)).expect("bin");
            let b = calib.label_to_box(r, true);
            assert!(
                cloud.count_in(&b) > 5,
                "scene {scene} frame {} track {}: {} points",
                r.frame,
                r.track_id,
                cloud.count_in(&b)
            );
        }
    }
}
