//! Per-stage wall times of the learned tracker, for benchmarks: the stages add their time to
//! the current frame, and the benchmark closes each frame with its total step time.

use std::sync::{Arc, Mutex};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Whatever the step spends outside the other stages: candidate crops, resampling, the
    /// model update (computed at [`StageTimings::end_frame`] from the frame's total).
    Preprocess,
    /// Search and model rasters.
    Bev,
    /// Template and search graphs.
    Rpn,
    /// The PointNet graph over candidates and model.
    PointNet,
    /// Ranking, decoding, similarities.
    Postprocess,
}

impl Stage {
    pub const ALL: [Stage; 5] = [
        Stage::Preprocess,
        Stage::Bev,
        Stage::Rpn,
        Stage::PointNet,
        Stage::Postprocess,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Preprocess => "preprocess",
            Stage::Bev => "BEV",
            Stage::Rpn => "RPN",
            Stage::PointNet => "PointNet",
            Stage::Postprocess => "postprocess",
        }
    }
}

/// Seconds per stage of every closed frame, and of the frame in progress.
#[derive(Debug, Clone, Default)]
pub struct StageTimings {
    current: [f64; 5],
    frames: Vec<[f64; 5]>,
    totals: Vec<f64>,
}

/// What the learned parts of one tracker write into.
pub type SharedTimings = Arc<Mutex<StageTimings>>;

/// Adds the time since `since` to `stage` of `timings`, if any.
pub fn record(timings: &Option<SharedTimings>, stage: Stage, since: Instant) {
    if let Some(t) = timings {
        let secs = since.elapsed().as_secs_f64();
        // A poisoned lock only means another thread panicked mid-update; timings stay usable.
        let mut t = t.lock().unwrap_or_else(|e| e.into_inner());
        t.add(stage, secs);
    }
}

impl StageTimings {
    pub fn add(&mut self, stage: Stage, secs: f64) {
        self.current[stage as usize] += secs;
    }

    /// Closes the frame whose step took `total_secs`; preprocess gets what the others did not.
    pub fn end_frame(&mut self, total_secs: f64) {
        let mut frame = self.current;
        let measured: f64 = frame[1..].iter().sum();
        frame[Stage::Preprocess as usize] += (total_secs - measured).max(0.0);
        self.frames.push(frame);
        self.totals.push(total_secs);
        self.current = [0.0; 5];
    }

    /// Drops the frame in progress (e.g. a tracklet start, which is not a step).
    pub fn discard_frame(&mut self) {
        self.current = [0.0; 5];
    }

    pub fn frames(&self) -> usize {
        self.frames.len()
    }

    /// The q-quantile (nearest rank) of a stage's per-frame milliseconds.
    pub fn stage_ms(&self, stage: Stage, q: f64) -> f64 {
        quantile(self.frames.iter().map(|f| f[stage as usize]).collect(), q) * 1e3
    }

    /// The mean of a stage's per-frame milliseconds.
    pub fn stage_mean_ms(&self, stage: Stage) -> f64 {
        let n = self.frames.len().max(1) as f64;
        self.frames.iter().map(|f| f[stage as usize]).sum::<f64>() / n * 1e3
    }

    /// The q-quantile of the per-frame step milliseconds.
    pub fn total_ms(&self, q: f64) -> f64 {
        quantile(self.totals.clone(), q) * 1e3
    }
}

/// The q-quantile (nearest rank) of `v`; NaN when empty.
pub fn quantile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preprocess_is_the_unmeasured_rest_of_the_frame() {
        let mut t = StageTimings::default();
        t.add(Stage::Bev, 0.002);
        t.add(Stage::Rpn, 0.005);
        t.end_frame(0.010);
        t.add(Stage::Rpn, 0.001);
        t.discard_frame();
        t.add(Stage::PointNet, 0.004);
        t.end_frame(0.004);
        assert_eq!(t.frames(), 2);
        assert!((t.stage_ms(Stage::Preprocess, 1.0) - 3.0).abs() < 1e-9);
        assert!((t.stage_ms(Stage::Rpn, 1.0) - 5.0).abs() < 1e-9);
        assert!((t.stage_ms(Stage::Rpn, 0.0)).abs() < 1e-9);
        assert!((t.total_ms(0.0) - 4.0).abs() < 1e-9);
    }
}
