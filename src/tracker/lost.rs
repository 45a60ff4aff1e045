//! The track's state (TRACKING, LOST, REACQUIRED) from its per-step confidence, with the
//! hysteresis of `[lost]` in `configs/bevtrack.toml`: one low frame does not lose a track and one
//! lucky frame does not find it again.

use serde::{Deserialize, Serialize};

use super::reacquire::ReacquireMode;
use crate::error::{Error, Result};

/// `[lost]` of `configs/bevtrack.toml`: when a track counts as lost or found, and how a lost
/// target is searched for (docs/lost.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LostConfig {
    /// A frame is on its target when its box overlaps the ground truth by at least this 3D IoU:
    /// the event the confidence is calibrated to predict.
    pub on_target_iou: f64,
    /// Weight of the newest score in the running mean the score-drop feature compares with.
    pub score_ema_weight: f64,
    /// TRACKING → LOST after `lost_frames` consecutive frames of confidence below `lost_below`.
    pub lost_below: f64,
    pub lost_frames: u32,
    /// LOST → REACQUIRED after `found_frames` consecutive frames of confidence at or above
    /// `found_above`; the next frame that is not lost again is TRACKING.
    pub found_above: f64,
    pub found_frames: u32,
    /// What the tracker does while LOST unless told otherwise (`off`, `tiles`, `scan`).
    pub reacquire: ReacquireMode,
    /// Tiles per axis of the widened search (odd: the centre tile sits on the predicted box).
    pub tiles_per_axis: usize,
    /// Tile spacing for generators that do not say how far one search reaches (m).
    pub tile_spacing_m: f64,
    /// Candidates of all tiles kept for the scorer, best by the generator's score.
    pub reacquire_candidates: usize,
    /// A widened candidate replaces the usual search's choice only if its score, less
    /// `reacquire_distance_weight` per metre from the predicted box, beats it by this much.
    pub switch_margin: f64,
    pub reacquire_distance_weight: f64,
    /// Coarse scan: spacing of the candidate grid (m) over the tiles' area.
    pub scan_spacing_m: f64,
    /// Coarse scan: a grid box needs at least this many points in its crop to be scored.
    pub scan_min_points: usize,
    /// Coarse scan: at most this many grid boxes are scored, those with the most points.
    pub scan_max_candidates: usize,
    /// The predicted box moves on by the last velocity for at most this many lost frames.
    pub coast_frames: u32,
    /// The model stays frozen for at most this many LOST frames of an episode.
    pub max_frozen_frames: u32,
}

impl LostConfig {
    /// Rejects values the state machine or the widened search cannot work with, naming the key.
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, why: String| Error::Config {
            origin: "[lost]".to_string(),
            message: format!("{key}: {why}"),
        };
        for (key, v) in [
            ("on_target_iou", self.on_target_iou),
            ("score_ema_weight", self.score_ema_weight),
            ("lost_below", self.lost_below),
            ("found_above", self.found_above),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(bad(key, format!("must lie in [0, 1], got {v}")));
            }
        }
        if self.found_above < self.lost_below {
            return Err(bad(
                "found_above",
                format!(
                    "must be at least lost_below ({}) for the hysteresis, got {}",
                    self.lost_below, self.found_above
                ),
            ));
        }
        for (key, v) in [
            ("switch_margin", self.switch_margin),
            ("reacquire_distance_weight", self.reacquire_distance_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, format!("must be finite and >= 0, got {v}")));
            }
        }
        for (key, v) in [
            ("tile_spacing_m", self.tile_spacing_m),
            ("scan_spacing_m", self.scan_spacing_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    key,
                    format!("must be a finite positive number, got {v}"),
                ));
            }
        }
        for (key, v) in [
            ("lost_frames", self.lost_frames as usize),
            ("found_frames", self.found_frames as usize),
            ("reacquire_candidates", self.reacquire_candidates),
            ("scan_max_candidates", self.scan_max_candidates),
        ] {
            if v == 0 {
                return Err(bad(key, "must be at least 1".to_string()));
            }
        }
        if self.tiles_per_axis.is_multiple_of(2) || self.tiles_per_axis > MAX_TILES_PER_AXIS {
            return Err(bad(
                "tiles_per_axis",
                format!(
                    "must be odd and at most {MAX_TILES_PER_AXIS}, got {}",
                    self.tiles_per_axis
                ),
            ));
        }
        Ok(())
    }
}

/// Each tile runs the generator once: 9 × 9 tiles already cost 81 RPN runs a lost frame.
pub const MAX_TILES_PER_AXIS: usize = 9;

/// Where a track stands after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum TrackState {
    #[default]
    Tracking,
    Lost,
    /// The frame a lost track is found again (one frame; TRACKING follows).
    Reacquired,
}

impl TrackState {
    pub fn as_str(self) -> &'static str {
        match self {
            TrackState::Tracking => "TRACKING",
            TrackState::Lost => "LOST",
            TrackState::Reacquired => "REACQUIRED",
        }
    }
}

impl std::fmt::Display for TrackState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The state machine: consecutive low and high frames counted against `[lost]`'s thresholds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LostMonitor {
    pub(super) state: TrackState,
    pub(super) low_run: u32,
    pub(super) high_run: u32,
}

impl LostMonitor {
    pub fn state(&self) -> TrackState {
        self.state
    }

    /// The state after a frame of `confidence`.
    pub fn update(&mut self, confidence: f64, config: &LostConfig) -> TrackState {
        self.state = match self.state {
            TrackState::Tracking | TrackState::Reacquired => {
                self.low_run = if confidence < config.lost_below {
                    self.low_run + 1
                } else {
                    0
                };
                if self.low_run >= config.lost_frames {
                    self.high_run = 0;
                    TrackState::Lost
                } else {
                    TrackState::Tracking
                }
            }
            TrackState::Lost => {
                self.high_run = if confidence >= config.found_above {
                    self.high_run + 1
                } else {
                    0
                };
                if self.high_run >= config.found_frames {
                    self.low_run = 0;
                    TrackState::Reacquired
                } else {
                    TrackState::Lost
                }
            }
        };
        self.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn config() -> LostConfig {
        LostConfig {
            lost_below: 0.3,
            lost_frames: 2,
            found_above: 0.6,
            found_frames: 2,
            ..Config::load(None).expect("embedded config").lost
        }
    }

    #[test]
    fn the_state_changes_only_after_the_configured_runs() {
        let c = config();
        let mut m = LostMonitor::default();
        let states: Vec<TrackState> = [0.9, 0.1, 0.8, 0.1, 0.2, 0.5, 0.7, 0.4, 0.7, 0.9, 0.1, 0.8]
            .iter()
            .map(|&x| m.update(x, &c))
            .collect();
        use TrackState::*;
        assert_eq!(
            states,
            [
                Tracking, Tracking, Tracking, Tracking, Lost, Lost, Lost, Lost, Lost, Reacquired,
                Tracking, Tracking
            ],
            "one low frame is not lost, a 0.5 between the thresholds keeps LOST, a high run \
             broken by a 0.4 starts again"
        );
    }

    #[test]
    fn a_config_without_hysteresis_or_with_bad_values_is_refused_by_key() {
        type Spoil = fn(&mut LostConfig);
        let bad: [(&str, Spoil); 3] = [
            ("found_above", |c| c.found_above = 0.2),
            ("tiles_per_axis", |c| c.tiles_per_axis = 4),
            ("lost_frames", |c| c.lost_frames = 0),
        ];
        for (key, spoil) in bad {
            let mut c = config();
            spoil(&mut c);
            let err = c.validate().unwrap_err().to_string();
            assert!(err.contains(key), "{key}: {err}");
        }
        assert!(config().validate().is_ok());
    }
}
