//! Per-frame latency of the learned tracker, stage by stage: one tracker at a time on the
//! calling thread, frames read before the clock starts, so the figures are the tracker's alone.
//! Shared by `bevtrack bench learned` and the experiment report.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::compose::build_tracker_timed;
use crate::error::Result;
use crate::geometry::{Box3, PointCloud};
use crate::kitti::{Dataset, Tracklet};
use crate::learned::{ModelBundle, StageTimings};
use crate::tracker::{LostSetup, TrackerConfig, TrackerOptions};

/// A tracklet's first box and the clouds of its frames, first frame included.
pub type Work = Vec<(Box3, Vec<PointCloud>)>;

/// The frames of `tracklets` (in order, tracklets of one frame skipped) until `steps` tracked
/// frames are collected, loaded into memory.
pub fn load_work(dataset: &Dataset, tracklets: &[Tracklet], steps: usize) -> Result<Work> {
    let mut work = Vec::new();
    let mut collected = 0;
    for t in tracklets {
        if collected >= steps {
            break;
        }
        if t.frames.len() < 2 {
            continue;
        }
        let take = t.frames.len().min(steps - collected + 1);
        let clouds = t.frames[..take]
            .iter()
            .map(|f| dataset.load_points(t.scene, f.frame))
            .collect::<Result<Vec<_>>>()?;
        collected += take - 1;
        work.push((t.frames[0].bbox, clouds));
    }
    Ok(work)
}

/// What [`measure`] saw.
pub struct LatencyRun {
    pub timings: StageTimings,
    pub failed_frames: usize,
    /// Mean time to open one tracker's ONNX Runtime sessions.
    pub startup_ms: f64,
    pub tracklets: usize,
}

/// Tracks `work` with fresh trackers of `options` and times every step and stage; with `lost`,
/// every step is judged as a served session's is.
pub fn measure(
    config: &TrackerConfig,
    options: &TrackerOptions,
    bundle: &ModelBundle,
    work: &Work,
    lost: Option<&LostSetup>,
) -> Result<LatencyRun> {
    let timings = Arc::new(Mutex::new(StageTimings::default()));
    let mut failed_frames = 0;
    let mut startup_secs = 0.0;
    for (seed, (first_box, clouds)) in work.iter().enumerate() {
        let built = Instant::now();
        let mut tracker =
            build_tracker_timed(config, options, Some(bundle), Some(timings.clone()))?;
        startup_secs += built.elapsed().as_secs_f64();
        tracker.set_lost_setup(lost.cloned());
        let Some((first, rest)) = clouds.split_first() else {
            continue;
        };
        tracker.start(first_box, first, seed as u64);
        for cloud in rest {
            let start = Instant::now();
            let result = tracker.step(cloud, None);
            let secs = start.elapsed().as_secs_f64();
            failed_frames += usize::from(result.is_err());
            // A poisoned lock only means another thread panicked mid-update.
            timings
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .end_frame(secs);
        }
    }
    let timings = timings.lock().unwrap_or_else(|e| e.into_inner()).clone();
    Ok(LatencyRun {
        timings,
        failed_frames,
        startup_ms: startup_secs * 1e3 / work.len().max(1) as f64,
        tracklets: work.len(),
    })
}
