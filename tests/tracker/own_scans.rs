//! `bevtrack track` on your own scans: one synthetic drive saved as KITTI `.bin`, binary PCD
//! and binary PLY gives the same boxes through the real tracker, the boxes follow the car, and
//! the command writes JSON Lines and a KITTI label file that read back to those boxes.

use std::path::Path;
use std::process::Command;

use bevtrack::config::Config;
use bevtrack::geometry::{Box3, PointCloud, iou3d};
use bevtrack::kitti::{Calib, read_label_file, write_velodyne};
use bevtrack::scan::list_scans;
use bevtrack::sequence::{FrameBox, track_scans};
use bevtrack::tracker::synthetic::{SceneSpec, moving_object_sequence};
use bevtrack::tracker::{Aggregation, ScorerKind, SearchKind, SingleObjectTracker, TrackerOptions};

const FRAMES: usize = 8;
const SEED: u64 = 3;

fn f32_bytes(cloud: &PointCloud, big_endian: bool) -> Vec<u8> {
    cloud
        .points
        .iter()
        .flatten()
        .flat_map(|v| {
            if big_endian {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            }
        })
        .collect()
}

/// PCL's documented binary layout: the header, then the records packed.
fn write_pcd_binary(path: &Path, cloud: &PointCloud) {
    let n = cloud.len();
    let mut bytes = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\n\
         SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\n\
         VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    .into_bytes();
    bytes.extend(f32_bytes(cloud, false));
    std::fs::write(path, bytes).expect("write pcd");
}

/// The PLY specification's binary big-endian layout.
fn write_ply_binary(path: &Path, cloud: &PointCloud) {
    let mut bytes = format!(
        "ply\nformat binary_big_endian 1.0\nelement vertex {}\nproperty float x\n\
         property float y\nproperty float z\nproperty float intensity\nend_header\n",
        cloud.len()
    )
    .into_bytes();
    bytes.extend(f32_bytes(cloud, true));
    std::fs::write(path, bytes).expect("write ply");
}

fn options() -> TrackerOptions {
    TrackerOptions {
        search: SearchKind::Kalman,
        candidates: 64,
        aggregation: Aggregation::All,
        scorer: ScorerKind::Chamfer,
    }
}

fn track(dir: &Path, init: &Box3) -> Vec<FrameBox> {
    let config = Config::load(None).expect("embedded config").tracker;
    let mut tracker = SingleObjectTracker::new(&config, &options()).expect("tracker");
    let scans = list_scans(dir).expect("scans");
    assert_eq!(scans.len(), FRAMES);
    track_scans(&scans, init, &mut tracker, SEED, 200_000).expect("tracked")
}

#[test]
fn bin_pcd_and_ply_of_one_drive_give_the_same_boxes_that_follow_the_car() {
    let spec = SceneSpec {
        frames: FRAMES,
        ..SceneSpec::default()
    };
    let seq = moving_object_sequence(&spec, 11);
    let root = tempfile::tempdir().expect("tempdir");
    let dirs = ["bin", "pcd", "ply"].map(|d| root.path().join(d));
    for (i, frame) in seq.frames.iter().enumerate() {
        write_velodyne(&dirs[0].join(format!("{i:06}.bin")), frame).expect("bin");
        std::fs::create_dir_all(&dirs[1]).expect("mkdir");
        std::fs::create_dir_all(&dirs[2]).expect("mkdir");
        write_pcd_binary(&dirs[1].join(format!("{i:06}.pcd")), frame);
        write_ply_binary(&dirs[2].join(format!("{i:06}.ply")), frame);
    }
    let runs = dirs.each_ref().map(|d| track(d, &seq.boxes[0]));
    let strip = |run: &[FrameBox]| -> Vec<([f64; 7], Option<f64>, usize, usize)> {
        run.iter()
            .map(|b| (b.bbox, b.score, b.candidates, b.points))
            .collect()
    };
    assert_eq!(strip(&runs[0]), strip(&runs[1]), ".bin and .pcd differ");
    assert_eq!(strip(&runs[0]), strip(&runs[2]), ".bin and .ply differ");

    let tracked = &runs[0][1..];
    assert!(
        tracked
            .iter()
            .all(|b| b.error.is_none() && b.score.is_some() && b.candidates == 64)
    );
    let mean_iou = tracked
        .iter()
        .zip(&seq.boxes[1..])
        .map(|(b, gt)| iou3d(&Box3::from_array(b.bbox), gt))
        .sum::<f64>()
        / tracked.len() as f64;
    assert!(mean_iou > 0.5, "mean IoU {mean_iou:.3}");
    // The car moves 0.5 m a frame: a tracker that stood still would end 3.5 m behind.
    let last = Box3::from_array(runs[0][FRAMES - 1].bbox);
    assert!(last.center_distance(&seq.boxes[FRAMES - 1]) < 1.0);
}

#[test]
fn the_track_command_writes_json_lines_and_kitti_labels_of_the_same_boxes() {
    let spec = SceneSpec {
        frames: FRAMES,
        ..SceneSpec::default()
    };
    let seq = moving_object_sequence(&spec, 11);
    let root = tempfile::tempdir().expect("tempdir");
    let scans = root.path().join("scans");
    std::fs::create_dir_all(&scans).expect("mkdir");
    for (i, frame) in seq.frames.iter().enumerate() {
        write_pcd_binary(&scans.join(format!("scan_{i:03}.pcd")), frame);
    }
    let b = seq.boxes[0].to_array();
    let init = b.map(|v| v.to_string()).join(",");
    let out = root.path().join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(["track", "--frames"])
        .arg(&scans)
        .args([
            "--init-box",
            &init,
            "--class",
            "Car",
            "--candidates",
            "64",
            "--seed",
        ])
        .arg(SEED.to_string())
        .arg("--out")
        .arg(&out)
        .output()
        .expect("bevtrack runs");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );

    let text = std::fs::read_to_string(out.join("boxes.jsonl")).expect("boxes.jsonl");
    let lines: Vec<FrameBox> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("a frame box"))
        .collect();
    let expected = track(&scans, &seq.boxes[0]);
    assert_eq!(lines.len(), FRAMES);
    for (got, want) in lines.iter().zip(&expected) {
        assert_eq!(
            (got.frame, &got.file, got.bbox, got.score),
            (want.frame, &want.file, want.bbox, want.score)
        );
    }
    assert_eq!(lines[3].file, "scan_003.pcd");

    let calib = Calib::read(&out.join("calib.txt")).expect("calib.txt");
    let rows = read_label_file(&out.join("labels.txt")).expect("labels.txt");
    assert_eq!(rows.len(), FRAMES);
    for (row, want) in rows.iter().zip(&expected) {
        assert_eq!(row.class.as_str(), "Car");
        let back = calib.label_to_box(row, true);
        // The label file keeps six decimals.
        assert!(
            back.center_distance(&Box3::from_array(want.bbox)) < 1e-4,
            "frame {}",
            row.frame
        );
    }

    // A bad scan stops the run with its name.
    std::fs::write(scans.join("scan_004.pcd"), b"VERSION 0.7\nFIELDS x\n").expect("write");
    let run = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(["track", "--frames"])
        .arg(&scans)
        .args(["--init-box", &init, "--out"])
        .arg(&out)
        .output()
        .expect("bevtrack runs");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && stderr.contains("scan_004.pcd"),
        "{stderr}"
    );
}
