//! Tracklets → [`FrameRecord`]s: every tracklet tracked once from its ground-truth first frame
//! to its last annotated frame (docs/protocol.md#one-pass-evaluation), tracklets in parallel, results independent of
//! the thread count and the scheduling.

use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::record::{BestProposal, FrameRecord, ScoredBox, record_order};
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud, iou3d};
use crate::kitti::{Dataset, ObjectClass, Tracklet, TrackletFrame};
use crate::tracker::{LostPlan, SingleObjectTracker, StepOutput, TrackState};

/// Where the runner gets a frame's points from ([`Dataset`] on disk; a service may feed its own).
pub trait PointSource: Sync {
    fn load_points(&self, scene: u32, frame: u32) -> Result<PointCloud>;
}

impl PointSource for Dataset {
    fn load_points(&self, scene: u32, frame: u32) -> Result<PointCloud> {
        Dataset::load_points(self, scene, frame)
    }
}

/// How the tracklets are run (the tracker's own settings are in the tracker).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Base seed; each tracklet's seed is derived from it and the tracklet's identity.
    pub seed: u64,
    /// Centre each frame's search on the current ground truth (SC3D's idealised setting).
    pub oracle: bool,
    /// Record the candidate closest to the ground truth.
    pub best_proposal: bool,
    /// Worker threads (1 gives the cleanest latency numbers).
    pub threads: usize,
    /// Show a progress bar over frames (drawn only on a terminal).
    pub progress: bool,
    /// Record each frame's best candidates and their scores (0: none).
    pub top_candidates: usize,
    /// Judge every step (confidence, state, re-acquisition) by this plan; None: the paper's
    /// tracker, every frame TRACKING.
    pub lost: Option<std::sync::Arc<LostPlan>>,
    /// Record each step's confidence features.
    pub features: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            seed: 0,
            oracle: false,
            best_proposal: false,
            threads: 1,
            progress: false,
            top_candidates: 0,
            lost: None,
            features: false,
        }
    }
}

/// The seed of one tracklet: a hash of the base seed, scene and track id, so a tracklet draws the
/// same random numbers whichever thread runs it and whatever ran before.
pub fn tracklet_seed(seed: u64, scene: u32, track_id: i64) -> u64 {
    let mut z = seed;
    for v in [u64::from(scene), track_id as u64] {
        z = splitmix64(z ^ splitmix64(v));
    }
    z
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Tracks every tracklet with a fresh tracker from `make_tracker` (given the tracklet's class)
/// and returns all frame records
/// sorted by (class, scene, track_id, frame). Data errors (unreadable scans) abort the run; a
/// tracker failure on a frame is recorded on that frame and tracking goes on.
pub fn run_tracklets<S, F>(
    source: &S,
    tracklets: &[Tracklet],
    make_tracker: F,
    options: &RunOptions,
) -> Result<Vec<FrameRecord>>
where
    S: PointSource,
    F: Fn(ObjectClass) -> Result<SingleObjectTracker> + Sync,
{
    if options.threads == 0 {
        return Err(Error::InvalidArgument(
            "--threads must be at least 1".into(),
        ));
    }
    let total: usize = tracklets.iter().map(|t| t.frames.len()).sum();
    let progress = progress_bar("eval", total as u64, options.progress);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()
        .map_err(|e| {
            Error::InvalidArgument(format!("cannot start {} threads: {e}", options.threads))
        })?;
    let per_tracklet: Vec<Vec<FrameRecord>> = pool.install(|| {
        tracklets
            .par_iter()
            .map(|t| {
                let mut tracker = make_tracker(t.class)?;
                run_tracklet(source, t, &mut tracker, options, &progress)
            })
            .collect::<Result<_>>()
    })?;
    progress.finish_and_clear();
    let mut records: Vec<FrameRecord> = per_tracklet.into_iter().flatten().collect();
    records.sort_by_key(record_order);
    Ok(records)
}

/// The frame progress bar of an evaluation (local or fleet), hidden unless `show`.
pub fn progress_bar(label: &str, total: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(&format!(
        "{{spinner}} {label} [{{elapsed_precise}}] {{wide_bar}} {{pos}}/{{len}} frames ({{per_sec}}, eta {{eta}})"
    )) {
        bar.set_style(style);
    }
    bar
}

/// One tracklet, first frame to last.
pub fn run_tracklet<S: PointSource>(
    source: &S,
    tracklet: &Tracklet,
    tracker: &mut SingleObjectTracker,
    options: &RunOptions,
    progress: &ProgressBar,
) -> Result<Vec<FrameRecord>> {
    let Some((first, rest)) = tracklet.frames.split_first() else {
        return Ok(Vec::new());
    };
    let points = source.load_points(tracklet.scene, first.frame)?;
    let seed = tracklet_seed(options.seed, tracklet.scene, tracklet.track_id);
    if let Some(plan) = &options.lost {
        tracker.set_lost_setup(Some(plan.setup(Some(tracklet.class))));
    }
    let started = Instant::now();
    tracker.start(&first.bbox, &points, seed);
    let mut records = TrackletRecords::start(
        tracklet,
        first,
        &points,
        elapsed_ms(started),
        options.best_proposal,
        progress,
    )
    .with_top_candidates(options.top_candidates)
    .with_features(options.features);
    for gt in rest {
        let points = source.load_points(tracklet.scene, gt.frame)?;
        let started = Instant::now();
        let result = tracker.step(&points, options.oracle.then_some(&gt.bbox));
        let latency_ms = elapsed_ms(started);
        let result = result
            .and_then(checked)
            .map(|out| {
                let n = out.candidates.len();
                (out, n)
            })
            .map_err(|e| e.to_string());
        records.frame(gt, &points, result, latency_ms);
    }
    Ok(records.finish())
}

/// One tracklet's records, built frame by frame the same way by the local evaluator and the
/// fleet client: the first frame is the ground truth, a failed frame keeps the last good box.
pub struct TrackletRecords<'a> {
    tracklet: &'a Tracklet,
    best_proposal: bool,
    top_candidates: usize,
    features: bool,
    last_good: Box3,
    records: Vec<FrameRecord>,
    progress: &'a ProgressBar,
}

impl<'a> TrackletRecords<'a> {
    /// Records the first (ground-truth) frame `first` of `tracklet`, whose start took
    /// `latency_ms`.
    pub fn start(
        tracklet: &'a Tracklet,
        first: &TrackletFrame,
        points: &PointCloud,
        latency_ms: f64,
        best_proposal: bool,
        progress: &'a ProgressBar,
    ) -> Self {
        let best = best_proposal.then(|| BestProposal::single(&first.bbox, &first.bbox));
        let mut records = Vec::with_capacity(tracklet.frames.len());
        records.push(record(
            tracklet,
            first,
            points,
            &first.bbox,
            latency_ms,
            best,
        ));
        progress.inc(1);
        TrackletRecords {
            tracklet,
            best_proposal,
            top_candidates: 0,
            features: false,
            last_good: first.bbox,
            records,
            progress,
        }
    }

    /// Also records each tracked frame's `k` best candidates (0: none).
    pub fn with_top_candidates(mut self, k: usize) -> Self {
        self.top_candidates = k;
        self
    }

    /// Also records each tracked frame's confidence features.
    pub fn with_features(mut self, on: bool) -> Self {
        self.features = on;
        self
    }

    /// Records one tracked frame: the step's output and how many candidates it scored, or why
    /// it failed.
    pub fn frame(
        &mut self,
        gt: &TrackletFrame,
        points: &PointCloud,
        result: std::result::Result<(StepOutput, usize), String>,
        latency_ms: f64,
    ) {
        let rec = match result {
            Ok((out, num_candidates)) => {
                self.last_good = out.pred;
                let mut rec = tracked_record(
                    self.tracklet,
                    gt,
                    points,
                    &out,
                    num_candidates,
                    latency_ms,
                    self.best_proposal,
                );
                if self.top_candidates > 0 {
                    rec.top_candidates = Some(ScoredBox::best(
                        &out.candidates,
                        &out.scores,
                        self.top_candidates,
                    ));
                }
                if self.features {
                    rec.features = out.features.map(|f| f.0.to_vec());
                }
                rec
            }
            Err(error) => {
                let mut rec = failed_record(
                    self.tracklet,
                    gt,
                    points,
                    &self.last_good,
                    error,
                    latency_ms,
                    self.best_proposal,
                );
                // A failed step changes nothing the tracker owns, its state included.
                rec.state = self
                    .records
                    .last()
                    .map_or(TrackState::Tracking, |r| r.state);
                rec
            }
        };
        self.records.push(rec);
        self.progress.inc(1);
    }

    pub fn finish(self) -> Vec<FrameRecord> {
        self.records
    }
}

/// The record of a frame the tracker handled; `num_candidates` is how many it scored (a remote
/// tracker may send back fewer boxes than it scored).
fn tracked_record(
    tracklet: &Tracklet,
    gt: &TrackletFrame,
    points: &PointCloud,
    out: &StepOutput,
    num_candidates: usize,
    latency_ms: f64,
    best_proposal: bool,
) -> FrameRecord {
    let best = best_proposal.then(|| {
        BestProposal::among(&out.candidates, &gt.bbox)
            .unwrap_or_else(|| BestProposal::single(&out.pred, &gt.bbox))
    });
    let mut rec = record(tracklet, gt, points, &out.pred, latency_ms, best);
    rec.score = Some(f64::from(out.score));
    rec.candidates = num_candidates;
    // As f32, what a server sends: local and fleet records stay equal.
    rec.confidence = out.confidence.map(|c| f64::from(c as f32));
    rec.state = out.state;
    rec
}

/// The record of a frame the tracker failed on: the last good box stands as the prediction and
/// tracking goes on from it.
fn failed_record(
    tracklet: &Tracklet,
    gt: &TrackletFrame,
    points: &PointCloud,
    last_good: &Box3,
    error: String,
    latency_ms: f64,
    best_proposal: bool,
) -> FrameRecord {
    tracing::warn!(
        scene = tracklet.scene,
        track_id = tracklet.track_id,
        frame = gt.frame,
        error = %error,
        "tracker failed; keeping the last good box"
    );
    let best = best_proposal.then(|| BestProposal::single(last_good, &gt.bbox));
    let mut rec = record(tracklet, gt, points, last_good, latency_ms, best);
    rec.error = Some(error);
    rec
}

/// A step that "succeeded" with a non-finite box or score is a failure too: its numbers would
/// poison every later frame and the JSON. (The fleet client checks server replies with it.)
pub fn checked(out: StepOutput) -> Result<StepOutput> {
    if !out.pred.is_finite() {
        return Err(Error::Tracker(format!(
            "non-finite predicted box {:?}",
            out.pred.to_array()
        )));
    }
    if !out.score.is_finite() {
        return Err(Error::Tracker(format!(
            "non-finite score {} of the chosen candidate",
            out.score
        )));
    }
    Ok(out)
}

fn elapsed_ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// The record of one frame before its score and candidate count are filled in (shared with
/// the fleet client, so both evaluators build records the same way).
fn record(
    tracklet: &Tracklet,
    gt: &TrackletFrame,
    points: &PointCloud,
    pred: &Box3,
    latency_ms: f64,
    best_proposal: Option<BestProposal>,
) -> FrameRecord {
    let b = &gt.bbox;
    FrameRecord {
        scene: tracklet.scene,
        track_id: tracklet.track_id,
        class: tracklet.class,
        frame: gt.frame,
        gt: b.to_array(),
        pred: pred.to_array(),
        iou3d: iou3d(pred, b),
        distance: pred.center_distance(b),
        score: None,
        candidates: 0,
        latency_ms,
        best_proposal,
        top_candidates: None,
        num_points: points.count_in(b),
        occluded: gt.occluded,
        range: (b.x * b.x + b.y * b.y + b.z * b.z).sqrt(),
        error: None,
        confidence: None,
        state: TrackState::Tracking,
        features: None,
    }
}
