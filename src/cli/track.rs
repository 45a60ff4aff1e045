//! `bevtrack track`: one object through a folder of your own scans (`.bin`, `.pcd`, `.ply`),
//! from a box on the first one; writes `boxes.jsonl`, a KITTI label file and its calibration.

use std::path::PathBuf;

use anyhow::Context;

use super::common::{ModelArgs, TrackerArgs};
use crate::compose;
use crate::config::Config;
use crate::geometry::Box3;
use crate::kitti::{Calib, ObjectClass};
use crate::scan::list_scans;
use crate::sequence::{track_scans, write_jsonl, write_labels};
use crate::server::config::DEFAULT_MAX_POINTS;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of scans, tracked in file-name order: KITTI `.bin`, `.pcd` (ascii, binary,
    /// binary_compressed) or `.ply` (ascii, binary), one format per folder.
    #[arg(long, value_name = "DIR")]
    pub frames: PathBuf,
    /// The object's box on the first scan: centre x,y,z (m), size l,w,h (m), yaw (rad), in the
    /// scans' frame (x forward, y left, z up, as KITTI's velodyne).
    #[arg(long, value_name = "X,Y,Z,L,W,H,YAW", value_parser = parse_box, allow_hyphen_values = true)]
    pub init_box: Box3,
    /// The object's class: Car, Van, Pedestrian or Cyclist (written to the label file).
    #[arg(long, default_value = "Car", value_parser = parse_object_class)]
    pub class: ObjectClass,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    #[command(flatten)]
    pub learned: ModelArgs,
    /// Output folder (created): boxes.jsonl, labels.txt (KITTI tracking format), calib.txt.
    #[arg(long, value_name = "OUTDIR")]
    pub out: PathBuf,
    /// Most points a scan may hold: the server's per-frame limit (its default, or the same
    /// BEVTRACK_MAX_POINTS_PER_FRAME).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_POINTS, env = "BEVTRACK_MAX_POINTS_PER_FRAME")]
    pub max_points: usize,
    /// KITTI calibration file for the label file's camera frame (default: a KITTI-like one,
    /// written beside the labels).
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// Seed of candidate and point sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: Args, config: &Config) -> anyhow::Result<()> {
    let scans =
        list_scans(&args.frames).with_context(|| format!("--frames {}", args.frames.display()))?;
    let calib = match &args.calib {
        Some(path) => Calib::read(path).context("--calib")?,
        None => Calib::kitti_default(),
    };
    let options = args.tracker.options();
    let dir = args.learned.dir();
    let models = compose::open_models(&options, &dir, config, args.learned.intra_threads(1))?;
    let mut tracker =
        compose::build_class_tracker(&config.tracker, &options, models.as_ref(), args.class)
            .context("invalid tracker settings")?;
    tracing::info!(scans = scans.len(), frames = %args.frames.display(), "tracking");
    let boxes = track_scans(
        &scans,
        &args.init_box,
        &mut tracker,
        args.seed,
        args.max_points,
    )?;

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create --out {}", args.out.display()))?;
    write_jsonl(&args.out.join("boxes.jsonl"), &boxes)?;
    write_labels(&args.out.join("labels.txt"), &boxes, args.class, &calib)?;
    calib.write(&args.out.join("calib.txt"))?;
    let failed = boxes.iter().filter(|b| b.error.is_some()).count();
    let mean_ms = boxes.iter().map(|b| b.latency_ms).sum::<f64>() / boxes.len() as f64;
    println!(
        "{} frames tracked ({failed} failed), {mean_ms:.1} ms per frame; results in {}",
        boxes.len(),
        args.out.display()
    );
    Ok(())
}

/// `x,y,z,l,w,h,yaw`: seven finite numbers, the sizes positive.
pub fn parse_box(s: &str) -> Result<Box3, String> {
    let values: Vec<f64> = s
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("'{s}': {e} (expected seven numbers x,y,z,l,w,h,yaw)"))?;
    let Ok(a) = <[f64; 7]>::try_from(values.as_slice()) else {
        return Err(format!(
            "'{s}' has {} numbers; expected seven: x,y,z,l,w,h,yaw",
            values.len()
        ));
    };
    if !(a.iter().all(|v| v.is_finite()) && a[3] > 0.0 && a[4] > 0.0 && a[5] > 0.0) {
        return Err(format!(
            "'{s}': every number must be finite and l, w, h positive"
        ));
    }
    Ok(Box3::from_array(a))
}

/// One of the four benchmark classes.
fn parse_object_class(s: &str) -> Result<ObjectClass, String> {
    match s {
        "Car" | "Van" | "Pedestrian" | "Cyclist" => s.parse(),
        _ => Err(format!(
            "unknown class '{s}' (expected one of Car, Van, Pedestrian, Cyclist)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_parse_and_bad_ones_say_why() {
        let b = parse_box("1,-2,0.5,4,1.8,1.5,-0.1").expect("parses");
        assert_eq!(b.to_array(), [1.0, -2.0, 0.5, 4.0, 1.8, 1.5, -0.1]);
        assert!(parse_box("1,2,3").unwrap_err().contains("has 3 numbers"));
        assert!(parse_box("1,2,3,0,1,1,0").unwrap_err().contains("positive"));
        assert!(
            parse_box("1,2,x,1,1,1,0")
                .unwrap_err()
                .contains("seven numbers")
        );
        assert!(parse_object_class("Truck").is_err());
    }
}
