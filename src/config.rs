//! The project configuration: `configs/bevtrack.toml`, embedded at build time so the binary
//! runs without the file, and overridable with `--config PATH`.

use std::path::Path;

use serde::Deserialize;

use crate::error::{Error, Result};

pub const DEFAULT_CONFIG_TOML: &str = include_str!("../configs/bevtrack.toml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub splits: SplitsConfig,
    pub tracker: crate::tracker::TrackerConfig,
    /// `[bev]`: the rasters shared with the Python trainer (validated on load when present).
    #[serde(default)]
    pub bev: Option<crate::bev::BevConfig>,
    /// The learned tracker's other sections, read by the Python trainer (training/); kept
    /// untyped here until the Rust side serves the model.
    #[serde(default)]
    pub rpn: Option<toml::Table>,
    #[serde(default)]
    pub siamese3d: Option<toml::Table>,
    #[serde(default)]
    pub train: Option<toml::Table>,
}

/// Scene ids of each split.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SplitsConfig {
    pub train: Vec<u32>,
    pub val: Vec<u32>,
    pub test: Vec<u32>,
}

impl SplitsConfig {
    /// Scenes of a named split. Any other name means every scene present in the data set, as
    /// the published loaders do (docs/protocol.md#splits); the caller supplies those.
    pub fn scenes(&self, split: &str, all: &[u32]) -> Vec<u32> {
        match split {
            "train" => self.train.clone(),
            "val" | "valid" => self.val.clone(),
            "test" => self.test.clone(),
            _ => all.to_vec(),
        }
    }
}

impl Config {
    pub fn from_toml(text: &str, origin: &str) -> Result<Config> {
        let config: Config = toml::from_str(text).map_err(|e| Error::Config {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        if let Some(bev) = &config.bev {
            bev.validate(origin)?;
        }
        Ok(config)
    }

    pub fn load(path: Option<&Path>) -> Result<Config> {
        match path {
            None => Config::from_toml(DEFAULT_CONFIG_TOML, "embedded configs/bevtrack.toml"),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
                Config::from_toml(&text, &p.display().to_string())
            }
        }
    }
}

/// A clap value's command-line spelling (`kalman`, `first-and-previous`, ...): how settings are
/// written in reports, summaries and requests to a server.
pub fn cli_name<T: clap::ValueEnum>(v: &T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_config_parses_with_protocol_splits() {
        let c = Config::load(None).expect("embedded config");
        assert_eq!(c.splits.test, vec![19, 20]);
        assert_eq!(c.splits.val, vec![17, 18]);
        assert_eq!(c.splits.train, (0..=16).collect::<Vec<_>>());
    }

    #[test]
    fn unknown_key_is_rejected_with_origin() {
        let text = format!("{DEFAULT_CONFIG_TOML}\n[bogus]\nx = 1\n");
        let err = Config::from_toml(&text, "t.toml").unwrap_err().to_string();
        assert!(err.contains("t.toml"), "{err}");
    }
}
