//! What a tracker keeps to know when its target is lost: the features' history, the calibrated
//! confidence, the state machine, and the last trusted box with its velocity (where a widened
//! search looks while the track is LOST).

use std::collections::BTreeMap;
use std::sync::Arc;

use super::confidence::{Calibration, Evidence, FeatureState, Features};
use super::lost::{LostConfig, LostMonitor, TrackState};
use super::reacquire::ReacquireMode;
use crate::geometry::Box3;
use crate::kitti::ObjectClass;

/// How a tracker judges its steps: the `[lost]` settings, the re-acquisition mode and, when one
/// was fitted for its class and settings, the calibration. Without one the confidence is
/// unknown and the state stays TRACKING.
#[derive(Debug, Clone)]
pub struct LostSetup {
    pub config: LostConfig,
    pub mode: ReacquireMode,
    pub calibration: Option<Arc<Calibration>>,
}

/// The lost setups of a run or a server: one `[lost]` and mode, a calibration per class where
/// one was fitted.
#[derive(Debug, Clone)]
pub struct LostPlan {
    pub config: LostConfig,
    pub mode: ReacquireMode,
    pub calibrations: BTreeMap<ObjectClass, Arc<Calibration>>,
}

impl LostPlan {
    /// The setup of a track of `class` (no calibration for an unknown class).
    pub fn setup(&self, class: Option<ObjectClass>) -> LostSetup {
        LostSetup {
            config: self.config.clone(),
            mode: self.mode,
            calibration: class.and_then(|c| self.calibrations.get(&c).cloned()),
        }
    }
}

/// The verdict on one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub features: Features,
    /// None without a calibration.
    pub confidence: Option<f64>,
    pub state: TrackState,
}

/// The last box the track trusted, how it moved, and how many frames ago.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Anchor {
    pub(super) bbox: Box3,
    pub(super) velocity: [f64; 2],
    pub(super) since: u32,
}

/// What one tracklet's watch carries from step to step: data only. The [`LostSetup`] that
/// judges it (settings, mode, calibration) is the server's or the run's, lent to each call, so
/// a snapshot of a track holds no calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct LostWatch {
    pub(super) features: FeatureState,
    pub(super) monitor: LostMonitor,
    pub(super) anchor: Option<Anchor>,
    /// Consecutive LOST steps so far.
    pub(super) lost_steps: u32,
}

impl LostWatch {
    /// A new tracklet from its ground-truth box, whose crop holds `points` points.
    pub fn start(first: &Box3, points: usize) -> Self {
        LostWatch {
            features: FeatureState::start(points),
            monitor: LostMonitor::default(),
            lost_steps: 0,
            anchor: Some(Anchor {
                bbox: *first,
                velocity: [0.0; 2],
                since: 0,
            }),
        }
    }

    pub fn state(&self) -> TrackState {
        self.monitor.state()
    }

    /// The last box the track trusted.
    pub fn anchor_box(&self) -> Option<Box3> {
        self.anchor.map(|a| a.bbox)
    }

    /// Whether the last step left the model frozen: the track is LOST, for at most
    /// `max_frozen_frames` steps (past them a stale model only keeps the confidence down, so
    /// the model follows the box again).
    pub fn frozen(&self, setup: &LostSetup) -> bool {
        self.state() == TrackState::Lost && self.lost_steps <= setup.config.max_frozen_frames
    }

    /// Whether the next step should search wider: the track is LOST and re-acquisition is on.
    pub fn widened(&self, setup: &LostSetup) -> Option<ReacquireMode> {
        let mode = setup.mode;
        (self.state() == TrackState::Lost && mode != ReacquireMode::Off).then_some(mode)
    }

    /// Where the target should be now: the last trusted box moved on by its velocity for as
    /// many frames as have passed (at most `coast_frames`).
    pub fn predicted(&self, setup: &LostSetup) -> Option<Box3> {
        self.anchor.map(|a| {
            let k = f64::from((a.since + 1).min(setup.config.coast_frames));
            Box3 {
                x: a.bbox.x + k * a.velocity[0],
                y: a.bbox.y + k * a.velocity[1],
                ..a.bbox
            }
        })
    }

    /// Judges a step and moves the history on. Call once per successful step.
    pub fn observe(&mut self, setup: &LostSetup, evidence: &Evidence<'_>) -> Verdict {
        let config = &setup.config;
        let features = self.features.next(evidence, config.score_ema_weight);
        let confidence = setup.calibration.as_ref().map(|c| c.confidence(&features));
        let state = match confidence {
            Some(c) => self.monitor.update(c, config),
            None => TrackState::Tracking,
        };
        self.lost_steps = if state == TrackState::Lost {
            self.lost_steps.saturating_add(1)
        } else {
            0
        };
        let trusted =
            state != TrackState::Lost && confidence.is_none_or(|c| c >= config.lost_below);
        if let Some(a) = &mut self.anchor {
            if trusted {
                let k = f64::from(a.since + 1);
                let step = [
                    (evidence.pred.x - a.bbox.x) / k,
                    (evidence.pred.y - a.bbox.y) / k,
                ];
                // Half the weight on the newest step: one noisy frame does not turn the track.
                a.velocity = [0, 1].map(|i| 0.5 * (a.velocity[i] + step[i]));
                a.bbox = *evidence.pred;
                a.since = 0;
            } else {
                a.since = a.since.saturating_add(1);
            }
        }
        Verdict {
            features,
            confidence,
            state,
        }
    }
}
