//! The `[bev]` section of `configs/bevtrack.toml`, typed: the same keys the Python trainer reads
//! (training/bevtrack_train/config.py `BevConfig`), validated the same way.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BevConfig {
    /// Occupancy slices N; the raster has N + 2 channels (slices, max height, density).
    pub vertical_slices: usize,
    /// Vertical extent kept, relative to the reference centre: [z_min_m, z_max_m).
    pub z_min_m: f64,
    pub z_max_m: f64,
    pub search_size_px: usize,
    pub search_extent_m: f64,
    pub model_size_px: usize,
    pub density_log_norm: f64,
}

impl BevConfig {
    pub fn channels(&self) -> usize {
        self.vertical_slices + 2
    }

    /// Pixel size shared by the search and the model rasters.
    pub fn cell_m(&self) -> f64 {
        self.search_extent_m / self.search_size_px as f64
    }

    /// The Python loader's checks, plus those that keep the Rust arithmetic meaningful.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let mut problems = Vec::new();
        if self.search_size_px % 2 != 1 || self.model_size_px % 2 != 1 {
            problems
                .push("[bev] raster sizes must be odd so the reference centre is a pixel centre");
        }
        if self.z_max_m.is_nan() || self.z_min_m.is_nan() || self.z_max_m <= self.z_min_m {
            problems.push("[bev] z_max_m must exceed z_min_m");
        }
        if self.vertical_slices < 1 {
            problems.push("[bev] vertical_slices must be >= 1");
        }
        if !(self.search_extent_m > 0.0 && self.search_extent_m.is_finite()) {
            problems.push("[bev] search_extent_m must be a positive number");
        }
        if !(self.density_log_norm > 1.0 && self.density_log_norm.is_finite()) {
            problems.push("[bev] density_log_norm must exceed 1");
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(Error::Config {
                origin: origin.to_string(),
                message: problems.join("; "),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::{Config, DEFAULT_CONFIG_TOML};

    #[test]
    fn embedded_bev_section_is_typed_and_valid() {
        let bev = Config::load(None)
            .expect("embedded config")
            .bev
            .expect("[bev]");
        assert_eq!(bev.channels(), bev.vertical_slices + 2);
        assert!(bev.search_size_px % 2 == 1 && bev.model_size_px % 2 == 1);
    }

    #[test]
    fn unknown_or_invalid_bev_keys_are_rejected() {
        let unknown = DEFAULT_CONFIG_TOML.replace("[bev]\n", "[bev]\nbogus_key = 1\n");
        let err = Config::from_toml(&unknown, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bogus_key"), "{err}");
        let even = DEFAULT_CONFIG_TOML.replace("model_size_px = 63", "model_size_px = 64");
        let err = Config::from_toml(&even, "t.toml").unwrap_err().to_string();
        assert!(err.contains("t.toml") && err.contains("odd"), "{err}");
    }
}
