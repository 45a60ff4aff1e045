//! `[tracker]` of `configs/bevtrack.toml`: every number the tracking step and its baselines use.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The tracker's numeric settings; the values and their provenance are documented in
/// `configs/bevtrack.toml`, the one place they are defined.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Candidate and model crops: the box enlarged by this factor in every dimension.
    pub crop_scale: f64,
    /// Points per shape for scorers that do not ask for their own count.
    pub shape_points: usize,
    /// Exhaustive grid: half extent of the x and y offsets (m), in the reference box's frame.
    pub grid_xy_half_extent_m: f64,
    /// Exhaustive grid: offsets per axis at the native candidate count.
    pub grid_xy_steps: usize,
    /// Exhaustive grid: half extent of the yaw offsets (degrees).
    pub grid_yaw_half_extent_deg: f64,
    /// Exhaustive grid: yaw offsets at the native candidate count.
    pub grid_yaw_steps: usize,
    /// SC3D "Kalman" sampler: the covariance (m², m², deg²) before any observation.
    pub kalman_initial_variance: [f64; 3],
    /// SC3D "Kalman" sampler: exponent on the min-max normalised scores.
    pub kalman_weight_power: f64,
    /// Particle filter: first-frame offset variance (m², m², deg²).
    pub particle_initial_variance: [f64; 3],
    /// Particle filter: motion noise variance added after resampling (m², m², deg²).
    pub particle_noise_variance: [f64; 3],
    /// Particle filter: exponent on the min-max normalised scores.
    pub particle_weight_power: f64,
    /// Smallest weight a scored candidate gets.
    pub score_weight_floor: f64,
    /// Aggregation `all`: most points the model keeps (seeded reservoir sample).
    pub model_max_points: usize,
    /// Chamfer scorer: points per candidate and model shape.
    pub chamfer_points: usize,
    /// Chamfer scorer: distance assigned when the candidate or the model is empty.
    pub chamfer_empty_distance_m: f64,
    /// Selection: weight of the generator's own candidate score added to the scorer's.
    pub proposal_score_weight: f64,
}

impl TrackerConfig {
    /// The exhaustive grid's native candidate count (7 × 7 × 3 = 147 with the shipped values).
    pub fn grid_candidate_count(&self) -> usize {
        self.grid_xy_steps * self.grid_xy_steps * self.grid_yaw_steps
    }

    /// Rejects values the tracker cannot work with, naming the `[tracker]` key.
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, why: &str| Error::Config {
            origin: "[tracker]".to_string(),
            message: format!("{key}: {why}"),
        };
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(
                    key,
                    &format!("must be a finite positive number, got {v}"),
                ))
            }
        };
        let non_negative = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(key, &format!("must be finite and >= 0, got {v}")))
            }
        };
        positive("crop_scale", self.crop_scale)?;
        non_negative("grid_xy_half_extent_m", self.grid_xy_half_extent_m)?;
        non_negative("grid_yaw_half_extent_deg", self.grid_yaw_half_extent_deg)?;
        for (key, v) in [
            ("kalman_initial_variance", self.kalman_initial_variance),
            ("particle_initial_variance", self.particle_initial_variance),
            ("particle_noise_variance", self.particle_noise_variance),
        ] {
            for x in v {
                non_negative(key, x)?;
            }
        }
        non_negative("kalman_weight_power", self.kalman_weight_power)?;
        non_negative("particle_weight_power", self.particle_weight_power)?;
        positive("score_weight_floor", self.score_weight_floor)?;
        if self.score_weight_floor > 1.0 {
            return Err(bad("score_weight_floor", "must be <= 1"));
        }
        positive("chamfer_empty_distance_m", self.chamfer_empty_distance_m)?;
        non_negative("proposal_score_weight", self.proposal_score_weight)?;
        for (key, v) in [
            ("shape_points", self.shape_points),
            ("grid_xy_steps", self.grid_xy_steps),
            ("grid_yaw_steps", self.grid_yaw_steps),
            ("model_max_points", self.model_max_points),
            ("chamfer_points", self.chamfer_points),
        ] {
            if v == 0 {
                return Err(bad(key, "must be at least 1"));
            }
        }
        Ok(())
    }
}
