//! Tracking one object through a folder of your own scans (`bevtrack track`): the first scan
//! starts the tracker on the given box, every later one steps it, and each frame's box goes to
//! JSON Lines and to a KITTI tracking label file.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::{Box3, wrap_angle};
use crate::kitti::{Calib, LabelRow, ObjectClass, write_label_file};
use crate::scan::read_scan;
use crate::tracker::SingleObjectTracker;

/// One frame's result (one line of `boxes.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameBox {
    /// Position in name order, from 0.
    pub frame: u32,
    /// The scan's file name.
    pub file: String,
    /// `[x, y, z, l, w, h, yaw]` in the scans' frame (the given box on frame 0; the last good
    /// box on a frame where the tracker failed).
    #[serde(rename = "box")]
    pub bbox: [f64; 7],
    /// The chosen candidate's score; null on frame 0 and on failed frames.
    pub score: Option<f64>,
    /// Candidates scored this frame.
    pub candidates: usize,
    /// Points of the scan (after missing returns are dropped).
    pub points: usize,
    /// Points inside the box.
    pub points_in_box: usize,
    pub latency_ms: f64,
    /// Why the tracker failed on this frame, if it did.
    pub error: Option<String>,
}

/// Tracks `init` through `scans` (read with at most `max_points` points each). An unreadable
/// scan stops the run with an error naming it; a frame the tracker fails on keeps the last good
/// box and tracking goes on.
pub fn track_scans(
    scans: &[PathBuf],
    init: &Box3,
    tracker: &mut SingleObjectTracker,
    seed: u64,
    max_points: usize,
) -> Result<Vec<FrameBox>> {
    let Some((first, rest)) = scans.split_first() else {
        return Err(Error::InvalidArgument("no scans to track".into()));
    };
    let points = read_scan(first, max_points)?;
    let started = Instant::now();
    tracker.start(init, &points, seed);
    let mut boxes = vec![frame_box(0, first, init, &points, elapsed_ms(started))];
    let mut last = *init;
    for (i, path) in rest.iter().enumerate() {
        let points = read_scan(path, max_points)?;
        let started = Instant::now();
        let result = tracker.step(&points, None);
        let latency = elapsed_ms(started);
        let frame = (i + 1) as u32;
        let record = match result {
            Ok(out) if out.pred.is_finite() && out.score.is_finite() => {
                last = out.pred;
                let mut b = frame_box(frame, path, &out.pred, &points, latency);
                b.score = Some(f64::from(out.score));
                b.candidates = out.candidates.len();
                b
            }
            other => {
                let error = other
                    .err()
                    .map_or_else(|| "non-finite box or score".to_string(), |e| e.to_string());
                tracing::warn!(file = %path.display(), %error, "tracker failed; keeping the last box");
                let mut b = frame_box(frame, path, &last, &points, latency);
                b.error = Some(error);
                b
            }
        };
        boxes.push(record);
    }
    Ok(boxes)
}

fn frame_box(
    frame: u32,
    path: &Path,
    bbox: &Box3,
    points: &crate::geometry::PointCloud,
    latency_ms: f64,
) -> FrameBox {
    FrameBox {
        frame,
        file: path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        bbox: bbox.to_array(),
        score: None,
        candidates: 0,
        points: points.len(),
        points_in_box: points.count_in(bbox),
        latency_ms,
        error: None,
    }
}

fn elapsed_ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// Writes one JSON object per frame.
pub fn write_jsonl(path: &Path, boxes: &[FrameBox]) -> Result<()> {
    let mut out = Vec::new();
    for b in boxes {
        serde_json::to_writer(&mut out, b)
            .map_err(|e| Error::InvalidArgument(format!("cannot encode frame {}: {e}", b.frame)))?;
        out.push(b'\n');
    }
    let mut file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    file.write_all(&out).map_err(|e| Error::io(path, e))
}

/// Writes the boxes as one KITTI tracking label file (track id 0, camera frame of `calib`,
/// R_rect applied): what KITTI tools and the devkit read. The 2D box is left at zero, since no
/// image is known.
pub fn write_labels(
    path: &Path,
    boxes: &[FrameBox],
    class: ObjectClass,
    calib: &Calib,
) -> Result<()> {
    let rows: Vec<LabelRow> = boxes
        .iter()
        .map(|b| {
            let velo = Box3::from_array(b.bbox);
            let (xyz, ry) = calib.box_to_label_pose(&velo, true);
            LabelRow {
                frame: b.frame,
                track_id: 0,
                class,
                truncated: 0.0,
                occluded: 0,
                alpha: wrap_angle(ry - xyz[0].atan2(xyz[2])),
                bbox2d: [0.0; 4],
                h: velo.h,
                w: velo.w,
                l: velo.l,
                x: xyz[0],
                y: xyz[1],
                z: xyz[2],
                rotation_y: ry,
                score: b.score,
            }
        })
        .collect();
    write_label_file(path, &rows)
}
