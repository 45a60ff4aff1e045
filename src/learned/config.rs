//! The numbers of `[bev]`, `[rpn]` and `[siamese3d]` the learned tracker serves with, typed
//! from our configuration (the keys only the trainer reads are left to it).

use serde::Deserialize;

use crate::bev::BevConfig;
use crate::config::Config;
use crate::error::{Error, Result};

/// The inference-time part of `[rpn]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RpnConfig {
    pub stride_px: usize,
    pub score_size: usize,
    pub anchor_count: usize,
    pub anchor_yaw_half_range_deg: f64,
    pub window_influence: f64,
    pub candidates: usize,
    /// Greedy NMS radius over the decoded proposal centres (m); 0 keeps the plain top C.
    pub nms_radius_m: f64,
}

impl RpnConfig {
    pub fn anchors(&self) -> usize {
        self.anchor_count * self.score_size * self.score_size
    }

    /// The K anchor yaws (rad), evenly over ±`anchor_yaw_half_range_deg`, in the Python's order
    /// of operations (`math.radians(-h + 2.0 * h * i / (k - 1))`).
    pub fn anchor_yaws_rad(&self) -> Vec<f64> {
        let k = self.anchor_count;
        let h = self.anchor_yaw_half_range_deg;
        if k == 1 {
            return vec![0.0];
        }
        (0..k)
            .map(|i| (-h + 2.0 * h * i as f64 / (k - 1) as f64).to_radians())
            .collect()
    }
}

/// The inference-time part of `[siamese3d]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Siamese3dConfig {
    pub points: usize,
    pub encoder_widths: Vec<usize>,
}

/// Everything the learned tracker takes from our configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedConfig {
    pub bev: BevConfig,
    pub rpn: RpnConfig,
    pub siamese3d: Siamese3dConfig,
    pub crop_scale: f64,
}

fn section<T: serde::de::DeserializeOwned>(table: Option<&toml::Table>, name: &str) -> Result<T> {
    let err = |message: String| Error::Config {
        origin: format!("[{name}]"),
        message,
    };
    let table = table.ok_or_else(|| err("missing (the learned tracker needs it)".into()))?;
    toml::Value::Table(table.clone())
        .try_into()
        .map_err(|e| err(e.to_string()))
}

impl LearnedConfig {
    pub fn from_config(config: &Config) -> Result<LearnedConfig> {
        let bev = config.bev.clone().ok_or_else(|| Error::Config {
            origin: "[bev]".into(),
            message: "missing (the learned tracker needs it)".into(),
        })?;
        let rpn: RpnConfig = section(config.rpn.as_ref(), "rpn")?;
        let siamese3d: Siamese3dConfig = section(config.siamese3d.as_ref(), "siamese3d")?;
        let bad = |origin: &str, message: &str| Error::Config {
            origin: origin.into(),
            message: message.into(),
        };
        if rpn.score_size == 0 || rpn.anchor_count == 0 || rpn.stride_px == 0 {
            return Err(bad(
                "[rpn]",
                "score_size, anchor_count and stride_px must be at least 1",
            ));
        }
        if !(0.0..=1.0).contains(&rpn.window_influence) {
            return Err(bad("[rpn]", "window_influence must be in [0, 1]"));
        }
        if !(rpn.nms_radius_m >= 0.0 && rpn.nms_radius_m.is_finite()) {
            return Err(bad("[rpn]", "nms_radius_m must be a finite number ≥ 0"));
        }
        if siamese3d.points == 0 || siamese3d.encoder_widths.is_empty() {
            return Err(bad(
                "[siamese3d]",
                "points must be at least 1 and encoder_widths non-empty",
            ));
        }
        Ok(LearnedConfig {
            bev,
            rpn,
            siamese3d,
            crop_scale: config.tracker.crop_scale,
        })
    }

    /// The PointNet embedding size (the last encoder width).
    pub fn embedding_dim(&self) -> usize {
        self.siamese3d.encoder_widths.last().copied().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_config_types_the_learned_sections() {
        let c = LearnedConfig::from_config(&Config::load(None).expect("config")).expect("learned");
        assert_eq!(
            c.rpn.anchors(),
            c.rpn.anchor_count * c.rpn.score_size.pow(2)
        );
        let yaws = c.rpn.anchor_yaws_rad();
        assert_eq!(yaws.len(), c.rpn.anchor_count);
        let h = c.rpn.anchor_yaw_half_range_deg.to_radians();
        assert!((yaws[0] + h).abs() < 1e-12 && (yaws[yaws.len() - 1] - h).abs() < 1e-12);
        assert!(c.embedding_dim() > 0);
    }
}
