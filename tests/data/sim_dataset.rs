//! The simulator's output against the acceptance checklist (docs/simulator.md#acceptance-tests):
//! KITTI format, per-frame sensor statistics, intensity, label semantics and determinism. Runs on
//! the `tiny` preset's test split (scenes 19–20), generated once per test binary.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bevtrack::kitti::{
    Calib, ClassFilter, Dataset, ObjectClass, layout, read_label_file, read_velodyne,
};
use bevtrack::sim::sensor::KITTI_ELEVATIONS_DEG;
use bevtrack::sim::{Preset, SimOptions, simulate};

struct Generated {
    _dir: tempfile::TempDir,
    root: PathBuf,
}

fn tiny_test_split() -> &'static Path {
    static DATA: OnceLock<Generated> = OnceLock::new();
    let g = DATA.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let root = dir.path().join("tiny");
        let mut opts = SimOptions::new(Preset::Tiny);
        opts.scenes = Some(vec![19, 20]);
        let report = simulate(&opts, &root, false).expect("simulate");
        assert_eq!(report.sequences, 2);
        println!(
            "tiny test split: {} frames at {:.1} frames/s",
            report.frames,
            report.frames_per_second()
        );
        Generated { _dir: dir, root }
    });
    &g.root
}

#[test]
fn files_follow_the_kitti_tracking_format() {
    let root = tiny_test_split();
    for scene in [19u32, 20] {
        let text = std::fs::read_to_string(layout::label_path(root, scene)).expect("labels");
        assert!(!text.is_empty());
        for line in text.lines() {
            assert!(!line.ends_with(' '), "trailing space: {line:?}");
            let f: Vec<&str> = line.split(' ').collect();
            assert_eq!(f.len(), 17, "{line}");
            for v in &f[5..] {
                let decimals = v.split('.').nth(1).map(str::len);
                assert_eq!(decimals, Some(6), "not %.6f: {v} in {line}");
            }
            if f[2] == "DontCare" {
                assert_eq!(
                    &f[1..6],
                    &["-1", "DontCare", "-1", "-1", "-10.000000"],
                    "{line}"
                );
                assert_eq!(
                    f[10..].join(" "),
                    "-1000.000000 -1000.000000 -1000.000000 -10.000000 -1.000000 -1.000000 -1.000000"
                );
            } else {
                assert!(["0", "1", "2"].contains(&f[3]), "truncation {line}");
                assert!(["0", "1", "2", "3"].contains(&f[4]), "occlusion {line}");
            }
        }
        let rows = read_label_file(&layout::label_path(root, scene)).expect("kitti reader");
        assert!(rows.iter().any(|r| r.class != ObjectClass::DontCare));
        let calib_text = std::fs::read_to_string(layout::calib_path(root, scene)).expect("calib");
        assert!(calib_text.contains("R_rect ") && calib_text.contains("Tr_velo_cam "));
        let calib = Calib::read(&layout::calib_path(root, scene)).expect("calib parses");
        assert_ne!(
            calib.r_rect,
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "R_rect = I"
        );
        let frames = std::fs::read_dir(layout::velodyne_path(root, scene, 0).parent().unwrap())
            .unwrap()
            .count();
        assert_eq!(frames, 6);
        // Labels recover velodyne boxes that hold the object's points (apply_rect = true).
        let cloud = read_velodyne(&layout::velodyne_path(root, scene, 0)).expect("bin");
        let near_car = rows.iter().find(|r| {
            r.frame == 0
                && r.class == ObjectClass::Car
                && r.occluded == 0
                && r.z < 25.0
                && r.truncated == 0.0
        });
        if let Some(r) = near_car {
            let b = calib.label_to_box(r, true);
            assert!(
                cloud.count_in(&b) > 30,
                "box {b:?} holds {} points",
                cloud.count_in(&b)
            );
        }
    }
}

#[test]
fn tracks_are_contiguous_with_fixed_dims_and_all_target_classes() {
    let ds = Dataset::open(tiny_test_split(), true).expect("open");
    assert_eq!(ds.scenes(), &[19, 20]);
    for class in [
        ObjectClass::Car,
        ObjectClass::Pedestrian,
        ObjectClass::Cyclist,
        ObjectClass::Van,
    ] {
        let t = ds
            .tracklets(&[19, 20], ClassFilter::Only(class))
            .expect("tracklets");
        assert!(!t.is_empty(), "no {class:?} track in the test split");
    }
    for t in ds
        .tracklets(&[19, 20], ClassFilter::All)
        .expect("tracklets")
    {
        let b0 = t.frames[0].bbox;
        for (k, f) in t.frames.iter().enumerate() {
            assert_eq!(
                f.frame,
                t.frames[0].frame + k as u32,
                "gap in track {}",
                t.track_id
            );
            assert_eq!((f.bbox.l, f.bbox.w, f.bbox.h), (b0.l, b0.w, b0.h));
        }
    }
}

fn rings(points: &[[f32; 4]]) -> Vec<std::ops::Range<usize>> {
    bevtrack::stats::split_rings(points)
}

#[test]
fn sensor_statistics_per_frame() {
    let root = tiny_test_split();
    let cloud = read_velodyne(&layout::velodyne_path(root, 19, 3)).expect("bin");
    let n = cloud.len();
    assert!((105_000..=135_000).contains(&n), "{n} points");
    let rs = rings(&cloud.points);
    assert_eq!(rs.len(), 64, "ring recovery from KITTI storage order");
    let mut medians = Vec::new();
    for r in &rs {
        assert!(r.len() <= 2160, "ring of {} points", r.len());
        let mut el: Vec<f64> = cloud.points[r.clone()]
            .iter()
            .map(|p| {
                (p[2] as f64)
                    .atan2((p[0] as f64).hypot(p[1] as f64))
                    .to_degrees()
            })
            .collect();
        el.sort_by(f64::total_cmp);
        medians.push(el[el.len() / 2]);
    }
    let close = medians
        .iter()
        .zip(KITTI_ELEVATIONS_DEG)
        .filter(|(m, t)| (*m - t).abs() < 0.1)
        .count();
    assert!(
        close >= 56,
        "only {close} of 64 ring elevations within 0.1° of the table"
    );
    let upper = (medians[0] - medians[31]) / 31.0;
    let lower = (medians[32] - medians[63]) / 31.0;
    assert!(
        (upper - 0.34).abs() < 0.02 && (lower - 0.49).abs() < 0.02,
        "{upper} {lower}"
    );
    let ranges: Vec<f64> = cloud
        .points
        .iter()
        .map(|p| ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) as f64).sqrt())
        .collect();
    assert!(ranges.iter().all(|r| *r <= 80.0 && *r > 1.4));
    // Ego self-occlusion: the lowest four lasers barely see the rear ±30°.
    let rear: usize = rs[60..]
        .iter()
        .flat_map(|r| cloud.points[r.clone()].iter())
        .filter(|p| (p[1] as f64).atan2(p[0] as f64).to_degrees().abs() > 150.0)
        .count();
    let expected = 4.0 * 2150.0 * 60.0 / 360.0;
    assert!(
        (rear as f64) < 0.2 * expected,
        "rear fill {rear} of {expected}"
    );
    // The scan seam is straight ahead: every ring starts just left of +x.
    let mut starts: Vec<f64> = rs
        .iter()
        .map(|r| {
            let p = cloud.points[r.start];
            (p[1] as f64).atan2(p[0] as f64).to_degrees()
        })
        .collect();
    starts.sort_by(f64::total_cmp);
    assert!(
        starts[32] < 1.0 && starts[0] >= 0.0 && starts[63] < 45.0,
        "ring starts {starts:?}"
    );
}

#[test]
fn intensity_statistics() {
    let root = tiny_test_split();
    let mut near = (0usize, 0usize);
    let mut far = (0usize, 0usize, 0.0f64);
    let mut sum = 0.0;
    let mut count = 0usize;
    for f in 0..6 {
        let cloud = read_velodyne(&layout::velodyne_path(root, 20, f)).expect("bin");
        for p in &cloud.points {
            let r = ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) as f64).sqrt();
            let v = p[3] as f64;
            assert!((0.0..=0.99f32).contains(&p[3]), "reflectance {v}");
            assert!(
                (v * 100.0 - (v * 100.0).round()).abs() < 1e-3,
                "not quantised: {v}"
            );
            sum += v;
            count += 1;
            if r < 20.0 {
                near.0 += 1;
                near.1 += usize::from(v == 0.0);
            } else if r >= 50.0 {
                far.0 += 1;
                far.1 += usize::from(v == 0.0);
                far.2 += v;
            }
        }
    }
    let mean = sum / count as f64;
    let zero_near = near.1 as f64 / near.0 as f64;
    let zero_far = far.1 as f64 / far.0.max(1) as f64;
    let mean_far = far.2 / far.0.max(1) as f64;
    println!(
        "mean {mean:.3} zeros<20m {zero_near:.3} zeros50-80 {zero_far:.3} mean50-80 {mean_far:.3}"
    );
    assert!((0.22..=0.30).contains(&mean), "mean {mean}");
    assert!((0.05..=0.11).contains(&zero_near), "zeros near {zero_near}");
    assert!(
        zero_far > 0.70 && mean_far < 0.08,
        "far {zero_far} {mean_far}"
    );
}

#[test]
fn same_seed_gives_identical_bytes_and_scenes_are_independent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = |name: &str, scenes: Vec<u32>, seed: Option<u64>| {
        let mut o = SimOptions::new(Preset::Tiny);
        o.frames = Some(2);
        o.scenes = Some(scenes);
        o.seed = seed;
        let root = dir.path().join(name);
        simulate(&o, &root, false).expect("simulate");
        root
    };
    let a = run("a", vec![20], None);
    let b = run("b", vec![18, 20], None);
    let c = run("c", vec![20], Some(99));
    let files = |root: &Path| {
        [
            layout::velodyne_path(root, 20, 0),
            layout::velodyne_path(root, 20, 1),
            layout::label_path(root, 20),
            layout::calib_path(root, 20),
        ]
        .map(|p| std::fs::read(p).expect("read"))
    };
    assert_eq!(
        files(&a),
        files(&b),
        "scene 20 must not depend on which other scenes run"
    );
    assert_ne!(
        files(&a)[0],
        files(&c)[0],
        "a different seed gives a different scan"
    );
}
