//! Pictures of evaluated tracklets: per frame a bird's-eye-view PNG of the scan around the
//! target with the ground truth, the prediction and the recorded top candidates, an animated
//! GIF of the tracklet and an MCAP recording for Foxglove (docs/own-data.md#pictures-of-tracks).
//!
//! Works from `frames.jsonl` and the data set alone, so any finished evaluation can be drawn;
//! candidates appear when the evaluation recorded them (`--top-candidates`, `--render-worst`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::record::FrameRecord;
use super::runner::PointSource;
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};
use crate::kitti::ObjectClass;
use crate::picture::{BevScene, BevView, draw_bev, encode_gif, encode_png};
use crate::recording::{RecordedFrame, Recording};

/// How the pictures are drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Side of each PNG, pixels.
    pub size_px: usize,
    /// Side of the square shown around the ground truth, metres.
    pub extent_m: f64,
    /// Points within this distance (BEV) of the ground truth go into the recording...
    pub record_radius_m: f64,
    /// ...at most this many, spread over them: a frame's scan as JSON would be megabytes.
    pub record_max_points: usize,
    /// Time per GIF frame, hundredths of a second (10: KITTI's 10 Hz).
    pub gif_delay_cs: u16,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            size_px: 480,
            extent_m: 24.0,
            record_radius_m: 25.0,
            record_max_points: 20_000,
            gif_delay_cs: 10,
        }
    }
}

/// A tracklet's identity in the records: (class, scene, track id).
pub type TrackletKey = (ObjectClass, u32, i64);

/// What was written for one tracklet, paths relative to the output folder.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackletRender {
    pub key: TrackletKey,
    pub frames: usize,
    pub dir: PathBuf,
    pub gif: PathBuf,
    pub recording: PathBuf,
    /// Mean 3D IoU over the tracklet's frames (its Success-like score).
    pub mean_iou: f64,
}

/// The records grouped by tracklet, frames in order.
pub fn by_tracklet(records: &[FrameRecord]) -> BTreeMap<TrackletKey, Vec<&FrameRecord>> {
    let mut groups: BTreeMap<TrackletKey, Vec<&FrameRecord>> = BTreeMap::new();
    for r in records {
        groups
            .entry((r.class, r.scene, r.track_id))
            .or_default()
            .push(r);
    }
    for frames in groups.values_mut() {
        frames.sort_by_key(|r| r.frame);
    }
    groups
}

/// The `n` tracklets of lowest mean 3D IoU (ties: by key), worst first.
pub fn worst_tracklets(records: &[FrameRecord], n: usize) -> Vec<TrackletKey> {
    let mut scored: Vec<(f64, TrackletKey)> = by_tracklet(records)
        .into_iter()
        .map(|(key, frames)| (mean_iou(&frames), key))
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    scored.into_iter().take(n).map(|(_, key)| key).collect()
}

fn mean_iou(frames: &[&FrameRecord]) -> f64 {
    frames.iter().map(|r| r.iou3d).sum::<f64>() / frames.len().max(1) as f64
}

/// The folder name of a tracklet: `SSSS-TRACK` (scene zero-padded as KITTI's files).
pub fn tracklet_dir(key: &TrackletKey) -> PathBuf {
    PathBuf::from(format!("{:04}-{}", key.1, key.2))
}

/// Draws one tracklet (`frames` of one key, in order) into `out/<tracklet_dir>/`:
/// `frame_FFFFFF.png`, `track.gif`, `track.mcap`.
pub fn render_tracklet<S: PointSource>(
    source: &S,
    frames: &[&FrameRecord],
    out: &Path,
    options: &RenderOptions,
) -> Result<TrackletRender> {
    let Some(first) = frames.first() else {
        return Err(Error::InvalidArgument("a tracklet without frames".into()));
    };
    let key = (first.class, first.scene, first.track_id);
    let dir = tracklet_dir(&key);
    let abs = out.join(&dir);
    std::fs::create_dir_all(&abs).map_err(|e| Error::io(&abs, e))?;
    let mcap_path = abs.join("track.mcap");
    let file = std::fs::File::create(&mcap_path).map_err(|e| Error::io(&mcap_path, e))?;
    let mut recording = Recording::new(std::io::BufWriter::new(file))?;
    let mut canvases = Vec::with_capacity(frames.len());
    for r in frames {
        let points = source.load_points(r.scene, r.frame)?;
        let gt = Box3::from_array(r.gt);
        let pred = Box3::from_array(r.pred);
        let candidates: Vec<(Box3, f64)> = r
            .top_candidates
            .iter()
            .flatten()
            .map(|c| (Box3::from_array(c.bbox), c.score))
            .collect();
        let view = BevView::around(&gt, options.extent_m, options.size_px);
        let scene = BevScene {
            points: Some(&points),
            ground_truth: Some(&gt),
            predictions: std::slice::from_ref(&pred),
            candidates: &candidates,
        };
        let canvas = draw_bev(&view, &scene);
        let png = abs.join(format!("frame_{:06}.png", r.frame));
        std::fs::write(&png, encode_png(&canvas)?).map_err(|e| Error::io(&png, e))?;
        canvases.push(canvas);
        let near = near(
            &points,
            &gt,
            options.record_radius_m,
            options.record_max_points,
        );
        recording.frame(&RecordedFrame {
            frame: r.frame,
            points: &near,
            ground_truth: Some(&gt),
            prediction: &pred,
            candidates: &candidates,
            score: r.score,
            iou3d: Some(r.iou3d),
            distance: Some(r.distance),
            num_candidates: r.candidates,
        })?;
    }
    recording.finish()?;
    let gif = abs.join("track.gif");
    std::fs::write(&gif, encode_gif(&canvases, options.gif_delay_cs)?)
        .map_err(|e| Error::io(&gif, e))?;
    Ok(TrackletRender {
        key,
        frames: frames.len(),
        gif: dir.join("track.gif"),
        recording: dir.join("track.mcap"),
        dir,
        mean_iou: mean_iou(frames),
    })
}

/// At most `max` of the points within `radius` (BEV) of the box centre, every n-th: a whole
/// 120k-point scan per frame would make a recording megabytes a frame of points no one looks at.
fn near(points: &PointCloud, b: &Box3, radius: f64, max: usize) -> PointCloud {
    let r2 = radius * radius;
    let inside: Vec<[f32; 4]> = points
        .points
        .iter()
        .filter(|p| {
            let (dx, dy) = (f64::from(p[0]) - b.x, f64::from(p[1]) - b.y);
            dx * dx + dy * dy <= r2
        })
        .copied()
        .collect();
    let stride = inside.len().div_ceil(max.max(1)).max(1);
    PointCloud::new(inside.into_iter().step_by(stride).collect())
}

/// The markdown section that links rendered tracklets (paths relative to the report, which
/// sits `prefix` above them).
pub fn renders_markdown(renders: &[TrackletRender], prefix: &Path) -> String {
    let mut md = String::from("\n## Worst tracklets\n\n");
    md.push_str("Lowest mean 3D IoU first; green: ground truth, red: prediction, candidates from purple (low score) to yellow (high).\n\n");
    md.push_str("| class | scene | track | frames | mean IoU | animation | recording |\n");
    md.push_str("|---|---|---|---|---|---|---|\n");
    for r in renders {
        let link = |p: &Path| prefix.join(p).display().to_string();
        // `write!` into a String cannot fail.
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {:.3} | [gif]({}) | [mcap]({}) |",
            r.key.0,
            r.key.1,
            r.key.2,
            r.frames,
            r.mean_iou,
            link(&r.gif),
            link(&r.recording)
        );
    }
    if let Some(first) = renders.first() {
        let _ = writeln!(
            md,
            "\n![worst tracklet]({})",
            prefix.join(&first.gif).display()
        );
    }
    md
}
