//! Bad KITTI input gets an error naming the file (and line), never a panic; KITTI's own gaps
//! (missing velodyne frames) are tolerated.

use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::kitti::{
    Calib, ClassFilter, Dataset, LabelRow, ObjectClass, layout, write_label_file, write_velodyne,
};

fn car_row(frame: u32, calib: &Calib, b: &Box3) -> LabelRow {
    let (xyz, ry) = calib.box_to_label_pose(b, true);
    LabelRow {
        frame,
        track_id: 3,
        class: ObjectClass::Car,
        truncated: 0.0,
        occluded: 0,
        alpha: 0.0,
        bbox2d: [100.0, 150.0, 200.0, 220.0],
        h: b.h,
        w: b.w,
        l: b.l,
        x: xyz[0],
        y: xyz[1],
        z: xyz[2],
        rotation_y: ry,
        score: None,
    }
}

fn small_dataset() -> (tempfile::TempDir, Vec<Box3>) {
    let dir = tempfile::tempdir().expect("tempdir");
    let calib = Calib::kitti_default();
    calib
        .write(&layout::calib_path(dir.path(), 19))
        .expect("calib");
    let boxes: Vec<Box3> = (0..4)
        .map(|i| Box3::new([10.0 + i as f64, 2.0, -0.9], [3.9, 1.6, 1.5], 0.1))
        .collect();
    let mut rows: Vec<LabelRow> = boxes
        .iter()
        .enumerate()
        .map(|(i, b)| car_row(i as u32, &calib, b))
        .collect();
    rows.push(LabelRow::dont_care(0, [1.0, 2.0, 3.0, 4.0]));
    write_label_file(&layout::label_path(dir.path(), 19), &rows).expect("labels");
    for frame in [0u32, 1, 3] {
        write_velodyne(
            &layout::velodyne_path(dir.path(), 19, frame),
            &PointCloud::new(vec![[10.0, 2.0, -0.9, 0.3]]),
        )
        .expect("bin");
    }
    (dir, boxes)
}

#[test]
fn written_dataset_reads_back_with_boxes_and_gaps() {
    let (dir, boxes) = small_dataset();
    let ds = Dataset::open(dir.path(), true).expect("open");
    let t = ds
        .tracklets(&[19, 20], ClassFilter::Only(ObjectClass::Car))
        .expect("tracklets");
    assert_eq!(t.len(), 1);
    assert_eq!(t[0].frames.len(), 4);
    for (f, b) in t[0].frames.iter().zip(boxes.iter()) {
        assert!(f.bbox.center_distance(b) < 1e-5, "{:?} vs {b:?}", f.bbox);
    }
    // Frame 2 has no .bin: one dummy point, as the published loaders substitute.
    assert_eq!(
        ds.load_points(19, 2)
            .expect("missing frame tolerated")
            .len(),
        1
    );
    assert_eq!(ds.load_points(19, 1).expect("frame").points[0][3], 0.3);
    assert!(
        ds.tracklets(&[19], ClassFilter::Only(ObjectClass::Van))
            .expect("none")
            .is_empty()
    );
    let a = ds.fingerprint(&[19]).expect("fingerprint");
    write_velodyne(
        &layout::velodyne_path(dir.path(), 19, 2),
        &PointCloud::new(vec![[0.0; 4]]),
    )
    .expect("bin");
    assert_ne!(
        a,
        ds.fingerprint(&[19]).expect("fingerprint"),
        "fingerprint sees the new frame"
    );
}

#[test]
fn missing_directory_and_bad_files_are_named() {
    let e = Dataset::open(std::path::Path::new("/nonexistent/kitti"), true)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/nonexistent/kitti") && e.contains("does not exist"),
        "{e}"
    );

    let (dir, _) = small_dataset();
    let label = layout::label_path(dir.path(), 19);
    let mut text = std::fs::read_to_string(&label).expect("read");
    text.push_str("4 3 Car 0 0 0.0 1 2 3\n");
    std::fs::write(&label, text).expect("write");
    let ds = Dataset::open(dir.path(), true).expect("open");
    let e = ds
        .tracklets(&[19], ClassFilter::All)
        .unwrap_err()
        .to_string();
    assert!(e.contains("0019.txt:6") && e.contains("17 columns"), "{e}");

    std::fs::write(layout::velodyne_path(dir.path(), 19, 0), [0u8; 17]).expect("write");
    let e = ds.load_points(19, 0).unwrap_err().to_string();
    assert!(
        e.contains("000000.bin") && e.contains("multiple of 16"),
        "{e}"
    );

    std::fs::write(layout::calib_path(dir.path(), 19), "P2: 1 2 3\n").expect("write");
    let e = ds.calib(19).unwrap_err().to_string();
    assert!(
        e.contains("0019.txt:1") && e.contains("expected 12 values"),
        "{e}"
    );
}

#[test]
fn class_filter_parses_and_rejects_unknown_names() {
    assert_eq!("All".parse::<ClassFilter>(), Ok(ClassFilter::All));
    assert_eq!(
        "Van".parse::<ClassFilter>(),
        Ok(ClassFilter::Only(ObjectClass::Van))
    );
    assert!(
        !ClassFilter::Only(ObjectClass::Car).accepts(ObjectClass::Van),
        "Van never merged into Car"
    );
    assert!(!ClassFilter::All.accepts(ObjectClass::PersonSitting));
    let e = "Bus".parse::<ClassFilter>().unwrap_err();
    assert!(e.contains("'Bus'"), "{e}");
}
