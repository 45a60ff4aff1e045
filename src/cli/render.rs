//! `bevtrack render`: pictures of an evaluation's tracklets (PNG frames, an animated GIF and
//! an MCAP recording each) from its frames.jsonl and the data set it ran on.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::config::Config;
use crate::eval::FrameRecord;
use crate::eval::render::{
    RenderOptions, TrackletRender, by_tracklet, render_tracklet, renders_markdown, worst_tracklets,
};
use crate::eval::report::{FRAMES_FILE, SUMMARY_JSON_FILE, SUMMARY_MD_FILE, read_frames};
use crate::eval::runner::PointSource;
use crate::kitti::Dataset;

/// Candidates recorded per frame for pictures when the evaluation was not told how many.
pub const DRAWN_CANDIDATES: usize = 8;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Data set root the evaluation ran on (the folder that holds `training/`).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// The evaluation's output folder (its frames.jsonl and summary.json).
    #[arg(long, value_name = "EVAL_OUT")]
    pub results: PathBuf,
    /// Where the pictures go: one folder per tracklet (frame_FFFFFF.png, track.gif, track.mcap).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Only this tracklet, as SCENE:TRACK_ID (e.g. 19:3); default: every tracklet.
    #[arg(long, value_name = "SCENE:TRACK", value_parser = parse_tracklet)]
    pub tracklet: Option<(u32, i64)>,
    /// Side of each picture, pixels.
    #[arg(long, default_value_t = RenderOptions::default().size_px)]
    pub size_px: usize,
    /// Side of the square shown around the ground truth, metres.
    #[arg(long, default_value_t = RenderOptions::default().extent_m)]
    pub extent_m: f64,
}

pub fn run(args: Args, _config: &Config) -> anyhow::Result<()> {
    let extent_ok = args.extent_m > 0.0 && args.extent_m.is_finite();
    if !((16..=4096).contains(&args.size_px) && extent_ok) {
        anyhow::bail!("--size-px must be in 16..=4096 and --extent-m a positive number");
    }
    let frames_path = args.results.join(FRAMES_FILE);
    let records = read_frames(&frames_path).context("--results")?;
    let dataset = Dataset::open(&args.data, apply_rect(&args.results)?)
        .with_context(|| format!("cannot open --data {}", args.data.display()))?;
    let groups = by_tracklet(&records);
    let options = RenderOptions {
        size_px: args.size_px,
        extent_m: args.extent_m,
        ..RenderOptions::default()
    };
    let mut rendered = 0;
    for ((_, scene, track_id), frames) in &groups {
        if args.tracklet.is_some_and(|t| t != (*scene, *track_id)) {
            continue;
        }
        let r = render_tracklet(&dataset, frames, &args.out, &options)?;
        println!(
            "{}: {} frames, {}",
            r.dir.display(),
            r.frames,
            r.gif.display()
        );
        rendered += 1;
    }
    if rendered == 0 {
        anyhow::bail!(
            "no tracklet {} in {}",
            args.tracklet
                .map_or_else(|| "at all".to_string(), |(s, t)| format!("{s}:{t}")),
            frames_path.display()
        );
    }
    println!("{rendered} tracklet(s) drawn into {}", args.out.display());
    Ok(())
}

/// Whether the evaluation placed its label boxes with R_rect (its summary.json says; the
/// pictures must use the same boxes as the records).
fn apply_rect(results: &Path) -> anyhow::Result<bool> {
    let path = results.join(SUMMARY_JSON_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    Ok(summary["config"]["apply_rect"].as_bool().unwrap_or(true))
}

/// Renders the `n` worst tracklets into `out/renders` and links them from `out/summary.md`
/// (`bevtrack eval --render-worst`).
pub fn render_worst<S: PointSource>(
    source: &S,
    records: &[FrameRecord],
    out: &Path,
    n: usize,
) -> anyhow::Result<Vec<TrackletRender>> {
    let groups = by_tracklet(records);
    let renders_dir = out.join("renders");
    let mut renders = Vec::new();
    for key in worst_tracklets(records, n) {
        if let Some(frames) = groups.get(&key) {
            renders.push(render_tracklet(
                source,
                frames,
                &renders_dir,
                &RenderOptions::default(),
            )?);
        }
    }
    let md_path = out.join(SUMMARY_MD_FILE);
    let mut md = std::fs::read_to_string(&md_path)
        .with_context(|| format!("cannot read {}", md_path.display()))?;
    md.push_str(&renders_markdown(&renders, Path::new("renders")));
    std::fs::write(&md_path, md).with_context(|| format!("cannot write {}", md_path.display()))?;
    println!(
        "{} worst tracklet(s) drawn into {}",
        renders.len(),
        renders_dir.display()
    );
    Ok(renders)
}

/// `SCENE:TRACK_ID`.
fn parse_tracklet(s: &str) -> Result<(u32, i64), String> {
    let (scene, track) = s
        .split_once(':')
        .ok_or_else(|| format!("'{s}': expected SCENE:TRACK_ID, e.g. 19:3"))?;
    let scene = scene
        .trim()
        .parse()
        .map_err(|e| format!("scene '{scene}': {e}"))?;
    let track = track
        .trim()
        .parse()
        .map_err(|e| format!("track id '{track}': {e}"))?;
    Ok((scene, track))
}

#[cfg(test)]
mod tests {
    #[test]
    fn tracklets_parse_as_scene_and_track() {
        assert_eq!(super::parse_tracklet("19:3"), Ok((19, 3)));
        assert!(
            super::parse_tracklet("19")
                .unwrap_err()
                .contains("SCENE:TRACK_ID")
        );
        assert!(super::parse_tracklet("a:3").is_err());
    }
}
