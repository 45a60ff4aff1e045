//! `bevtrack eval` end to end on a tiny synthetic KITTI data set written with the kitti writers:
//! two moving cars (surface points as a LIDAR sees them, over a ground plane), a static
//! pedestrian and DontCare rows that the Car evaluation must ignore.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bevtrack::eval::FrameRecord;
use bevtrack::eval::metrics;
use bevtrack::geometry::{Box3, PointCloud, iou3d};
use bevtrack::kitti::{
    Calib, Dataset, LabelRow, ObjectClass, layout, write_label_file, write_velodyne,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

const SCENE: u32 = 19; // a test-split scene
const FRAMES: u32 = 8;

/// The two cars' ground truth per frame (velodyne frame): car 1 drives along its heading at
/// 0.8 m/frame (8 m/s at 10 Hz), car 2 crosses at 0.6 m/frame.
fn car_boxes() -> Vec<(i64, Vec<Box3>)> {
    let car1 = (0..FRAMES)
        .map(|k| Box3::new([9.0 + 0.8 * k as f64, 3.0, -0.93], [4.2, 1.8, 1.6], 0.05))
        .collect();
    let car2 = (0..FRAMES)
        .map(|k| {
            Box3::new(
                [14.0, -9.0 + 0.6 * k as f64, -0.98],
                [3.9, 1.7, 1.5],
                std::f64::consts::FRAC_PI_2,
            )
        })
        .collect();
    vec![(1, car1), (2, car2)]
}

fn pedestrian_box() -> Box3 {
    Box3::new([6.0, -4.0, -0.85], [0.8, 0.6, 1.75], 0.0)
}

/// Points on the faces of `b` that face the sensor at the origin, spread by face area.
fn surface_points(b: &Box3, n: usize, rng: &mut ChaCha8Rng) -> Vec<[f32; 4]> {
    let s = b.to_local([0.0, 0.0, 0.0]);
    let half = [0.5 * b.l, 0.5 * b.w, 0.5 * b.h];
    let faces: Vec<(usize, f64, f64)> = [
        (0, 1.0, b.w * b.h),
        (0, -1.0, b.w * b.h),
        (1, 1.0, b.l * b.h),
        (1, -1.0, b.l * b.h),
        (2, 1.0, b.l * b.w),
    ]
    .into_iter()
    .filter(|&(axis, sign, _)| sign * s[axis] > half[axis])
    .collect();
    let total: f64 = faces.iter().map(|f| f.2).sum();
    (0..n)
        .map(|_| {
            let mut pick = rng.random::<f64>() * total;
            let &(axis, sign, _) = faces
                .iter()
                .find(|f| {
                    pick -= f.2;
                    pick <= 0.0
                })
                .unwrap_or(&faces[faces.len() - 1]);
            let mut q = [0.0; 3];
            for (i, v) in q.iter_mut().enumerate() {
                // Just inside the face, as LIDAR returns sit inside a KITTI box.
                *v = if i == axis {
                    sign * 0.97 * half[i]
                } else {
                    rng.random_range(-half[i]..half[i])
                };
            }
            let p = b.to_world(q);
            [p[0] as f32, p[1] as f32, p[2] as f32, 0.3]
        })
        .collect()
}

/// Writes the data set under `root`; labels placed with R_rect applied (geometrically right).
fn write_dataset(root: &Path) {
    let calib = Calib::kitti_default();
    calib.write(&layout::calib_path(root, SCENE)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut rows = Vec::new();
    let cars = car_boxes();
    for k in 0..FRAMES {
        let mut points = Vec::new();
        for _ in 0..3000 {
            let (x, y) = (rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
            points.push([x, y, -1.73, 0.1]);
        }
        let mut objects: Vec<(i64, ObjectClass, Box3)> = cars
            .iter()
            .map(|(id, boxes)| (*id, ObjectClass::Car, boxes[k as usize]))
            .collect();
        objects.push((3, ObjectClass::Pedestrian, pedestrian_box()));
        for (track_id, class, b) in objects {
            points.extend(surface_points(&b, 400, &mut rng));
            let (xyz, rotation_y) = calib.box_to_label_pose(&b, true);
            rows.push(LabelRow {
                frame: k,
                track_id,
                class,
                truncated: 0.0,
                occluded: (k % 3) as i32,
                alpha: 0.0,
                bbox2d: [100.0, 120.0, 200.0, 180.0],
                h: b.h,
                w: b.w,
                l: b.l,
                x: xyz[0],
                y: xyz[1],
                z: xyz[2],
                rotation_y,
                score: None,
            });
        }
        rows.push(LabelRow::dont_care(k, [0.0, 0.0, 50.0, 40.0]));
        write_velodyne(
            &layout::velodyne_path(root, SCENE, k),
            &PointCloud::new(points),
        )
        .unwrap();
    }
    write_label_file(&layout::label_path(root, SCENE), &rows).unwrap();
}

fn bevtrack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(args)
        .env("BEVTRACK_LOG", "warn")
        .output()
        .expect("run the bevtrack binary")
}

fn eval(data: &Path, out: &Path, extra: &[&str]) -> Output {
    let (data, out) = (data.to_str().unwrap(), out.to_str().unwrap());
    let mut args = vec![
        "eval",
        "--data",
        data,
        "--split",
        "test",
        "--class",
        "Car",
        "--search",
        "kalman",
        "--candidates",
        "64",
        "--out",
        out,
    ];
    if !extra.contains(&"--seed") {
        args.extend_from_slice(&["--seed", "5"]);
    }
    args.extend_from_slice(extra);
    bevtrack(&args)
}

fn assert_ok(out: &Output) {
    assert!(
        out.status.success(),
        "bevtrack failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
}

fn read_records(dir: &Path) -> Vec<FrameRecord> {
    bevtrack::eval::report::read_frames(&dir.join("frames.jsonl")).unwrap()
}

fn read_json(path: PathBuf) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Success/Precision of the zero-motion baseline: every frame predicted at the first box.
fn zero_motion_scores() -> (f64, f64) {
    let (mut overlaps, mut distances) = (Vec::new(), Vec::new());
    for (_, boxes) in car_boxes() {
        for b in &boxes {
            overlaps.push(iou3d(&boxes[0], b));
            distances.push(boxes[0].center_distance(b));
        }
    }
    (
        metrics::success(&overlaps).unwrap(),
        metrics::precision(&distances).unwrap(),
    )
}

#[test]
fn eval_tracks_the_synthetic_cars_and_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    let (data, out) = (dir.path().join("kitti"), dir.path().join("out"));
    write_dataset(&data);
    let run = eval(&data, &out, &["--best-proposal", "--threads", "1"]);
    assert_ok(&run);

    for f in [
        "frames.jsonl",
        "summary.json",
        "summary.md",
        "success.svg",
        "precision.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }

    // One record per labelled Car frame (the pedestrian and DontCare rows are not Cars), in
    // (class, scene, track, frame) order.
    let records = read_records(&out);
    assert_eq!(records.len(), 2 * FRAMES as usize);
    let keys: Vec<(i64, u32)> = records.iter().map(|r| (r.track_id, r.frame)).collect();
    let expected: Vec<(i64, u32)> = [1, 2]
        .into_iter()
        .flat_map(|t| (0..FRAMES).map(move |f| (t, f)))
        .collect();
    assert_eq!(keys, expected);

    let cars = car_boxes();
    for r in &records {
        assert_eq!(r.class, ObjectClass::Car);
        assert!(r.error.is_none(), "{r:?}");
        // Labels went through KITTI's text format and back: within its 1e-6 rounding.
        let truth = cars.iter().find(|(id, _)| *id == r.track_id).unwrap().1[r.frame as usize];
        for (a, b) in r.gt.iter().zip(truth.to_array()) {
            assert!((a - b).abs() < 1e-4, "gt {:?} vs written {:?}", r.gt, truth);
        }
        assert!(
            r.num_points >= 300,
            "surface points counted in the GT box: {r:?}"
        );
        let range = (truth.x.powi(2) + truth.y.powi(2) + truth.z.powi(2)).sqrt();
        assert!((r.range - range).abs() < 1e-3, "{r:?}");
        let best = r.best_proposal.as_ref().unwrap();
        if r.frame == 0 {
            // First frame: the ground truth, counted.
            assert!(r.iou3d > 1.0 - 1e-9, "{r:?}");
            assert_eq!(r.distance, 0.0);
            assert_eq!(r.pred, r.gt);
            assert_eq!(r.candidates, 0);
            assert!(r.score.is_none());
        } else {
            assert_eq!(r.candidates, 64);
            assert!(r.score.is_some());
            // The chosen box is one of the candidates, so the best one overlaps at least as well.
            assert!(best.iou3d >= r.iou3d - 1e-9, "{r:?}");
        }
    }

    // Better than not moving at all: the zero-motion baseline loses car 1 after five frames
    // (0.8 m/frame along a 4.2 m car) and car 2 sooner; a working tracker on clean surface
    // points must beat it clearly on both metrics.
    let summary = read_json(out.join("summary.json"));
    let car = &summary["classes"]["Car"];
    let (success, precision) = (
        car["success"].as_f64().unwrap(),
        car["precision"].as_f64().unwrap(),
    );
    let (base_s, base_p) = zero_motion_scores();
    println!(
        "Success {success:.2} Precision {precision:.2}; zero motion {base_s:.2} / {base_p:.2}"
    );
    assert!(
        success > base_s + 10.0,
        "Success {success} vs zero-motion {base_s}"
    );
    assert!(
        precision > base_p + 10.0,
        "Precision {precision} vs zero-motion {base_p}"
    );
    assert!(car["best_proposal"]["success"].as_f64().unwrap() >= success - 1e-9);
    assert_eq!(car["frames"], 2 * FRAMES);
    assert_eq!(car["tracklets"], 2);

    let config = &summary["config"];
    assert_eq!(config["search"], "kalman");
    assert_eq!(config["candidates"], 64);
    assert_eq!(config["aggregation"], "all");
    assert_eq!(config["oracle"], false);
    assert_eq!(config["seed"], 5);
    assert_eq!(config["apply_rect"], true);
    let dataset = Dataset::open(&data, true).unwrap();
    assert_eq!(
        summary["data_fingerprint"],
        dataset.fingerprint(&[19, 20]).unwrap()
    );
    let command = summary["command"].as_str().unwrap();
    assert!(
        command.contains("eval") && command.contains("--class Car"),
        "{command}"
    );
    assert!(summary["fps"].as_f64().unwrap() > 0.0);
    // For a look at the files: BEVTRACK_TEST_KEEP=/some/dir keeps the output folder.
    if let Ok(keep) = std::env::var("BEVTRACK_TEST_KEEP") {
        let _ = std::fs::remove_dir_all(&keep);
        std::fs::rename(&out, &keep).unwrap();
    }
}

/// The records without their wall-clock latency, which is the only field allowed to differ.
fn without_latency(mut records: Vec<FrameRecord>) -> Vec<FrameRecord> {
    for r in &mut records {
        r.latency_ms = 0.0;
    }
    records
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    write_dataset(&data);
    let (one, two) = (dir.path().join("t1"), dir.path().join("t2"));
    assert_ok(&eval(&data, &one, &["--threads", "1"]));
    assert_ok(&eval(&data, &two, &["--threads", "2"]));
    let (a, b) = (read_records(&one), read_records(&two));
    assert_eq!(without_latency(a.clone()), without_latency(b));
    // And a different seed changes the sampled candidates (the seed reaches the tracker).
    let three = dir.path().join("s9");
    assert_ok(&eval(&data, &three, &["--seed", "9"]));
    assert_ne!(without_latency(a), without_latency(read_records(&three)));
}

#[test]
fn no_rect_drops_r_rect_when_placing_the_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    write_dataset(&data);
    let (rect, no_rect) = (dir.path().join("rect"), dir.path().join("norect"));
    assert_ok(&eval(&data, &rect, &["--max-tracklets", "1", "--oracle"]));
    assert_ok(&eval(
        &data,
        &no_rect,
        &["--max-tracklets", "1", "--oracle", "--no-rect"],
    ));
    let (a, b) = (read_records(&rect), read_records(&no_rect));
    assert_eq!(
        a.len(),
        FRAMES as usize,
        "--max-tracklets 1 keeps one tracklet"
    );
    assert_eq!(a.len(), b.len());
    // kitti_default's R_rect turns ~0.5°: at ~10 m the unrectified box moves by centimetres.
    let shift = Box3::from_array(a[0].gt).center_distance(&Box3::from_array(b[0].gt));
    assert!(shift > 0.01, "R_rect made no difference: {shift}");
    assert_eq!(
        read_json(rect.join("summary.json"))["config"]["apply_rect"],
        true
    );
    let summary = read_json(no_rect.join("summary.json"));
    assert_eq!(summary["config"]["apply_rect"], false);
    assert_eq!(summary["config"]["oracle"], true);
}

#[test]
fn a_missing_data_directory_is_a_clear_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-kitti");
    let run = eval(&missing, &dir.path().join("out"), &[]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("no-such-kitti"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        !dir.path().join("out").exists(),
        "nothing written on bad input"
    );
}

#[test]
fn an_unknown_class_is_a_clear_error() {
    let run = bevtrack(&["eval", "--data", ".", "--out", "x", "--class", "Bus"]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("unknown class 'Bus'"), "{stderr}");
    assert!(stderr.contains("Pedestrian"), "lists the choices: {stderr}");
}

#[test]
fn zero_threads_and_empty_selections_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    write_dataset(&data);
    let run = eval(&data, &dir.path().join("o1"), &["--threads", "0"]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("--threads"));
    // The data set only has scene 19: the train split selects nothing.
    let (d, o) = (data.to_str().unwrap(), dir.path().join("o2"));
    let run = bevtrack(&[
        "eval",
        "--data",
        d,
        "--split",
        "train",
        "--class",
        "Van",
        "--out",
        o.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("no Van tracklets"), "{stderr}");
}
