//! The project configuration: `configs/bevtrack.toml`, embedded at build time so the binary
//! runs without the file, and overridable with `--config PATH`.

use std::path::Path;

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::kitti::ObjectClass;

pub const DEFAULT_CONFIG_TOML: &str = include_str!("../configs/bevtrack.toml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub splits: SplitsConfig,
    pub tracker: crate::tracker::TrackerConfig,
    /// `[lost]`: the confidence's label, the state machine's hysteresis, re-acquisition.
    pub lost: crate::tracker::LostConfig,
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
    /// `[classes.<Class>.<section>]`: keys that replace their section's for one class
    /// ([`Config::for_class`]); checked on load, merged on demand.
    #[serde(default)]
    pub classes: Option<toml::Table>,
    /// The file as parsed, before any class is merged in (what [`Config::for_class`] merges).
    #[serde(skip)]
    raw: toml::Table,
    #[serde(skip)]
    origin: String,
    /// The class whose overrides are merged in; None for the base sections.
    #[serde(skip)]
    pub object_class: Option<ObjectClass>,
}

/// The sections a class may override (the Python trainer's `CLASS_SECTIONS`): the learned
/// tracker's. `[tracker]` (the search grid, the crop scale, the samplers) is the paper's for every
/// class, so one `TrackerConfig` serves all sessions.
pub const CLASS_SECTIONS: [&str; 4] = ["bev", "rpn", "siamese3d", "train"];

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
        let raw: toml::Table = text.parse().map_err(|e: toml::de::Error| Error::Config {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        check_class_tables(&raw, origin)?;
        let config = Config::from_table(raw.clone(), raw, origin, None)?;
        // A bad override fails here, at start-up, not when a session of its class arrives.
        for class in ObjectClass::SOT {
            config.for_class(class)?;
        }
        Ok(config)
    }

    fn from_table(
        merged: toml::Table,
        raw: toml::Table,
        origin: &str,
        object_class: Option<ObjectClass>,
    ) -> Result<Config> {
        let where_ = match object_class {
            Some(c) => format!("{origin} (class {c})"),
            None => origin.to_string(),
        };
        let mut config: Config =
            toml::Value::Table(merged)
                .try_into()
                .map_err(|e: toml::de::Error| Error::Config {
                    origin: where_.clone(),
                    message: e.to_string(),
                })?;
        if let Some(bev) = &config.bev {
            bev.validate(&where_)?;
        }
        config.lost.validate().map_err(|e| Error::Config {
            origin: where_.clone(),
            message: e.to_string(),
        })?;
        config.raw = raw;
        config.origin = origin.to_string();
        config.object_class = object_class;
        Ok(config)
    }

    /// This configuration as `class` sees it: each `[classes.<class>.<section>]` key put over
    /// its section's (the same merge as the Python trainer's `load_config(path, class)`). A
    /// class without overrides gets the base sections.
    pub fn for_class(&self, class: ObjectClass) -> Result<Config> {
        let mut merged = self.raw.clone();
        let overrides = self
            .raw
            .get("classes")
            .and_then(|c| c.get(class.as_str()))
            .and_then(toml::Value::as_table);
        for (section, keys) in overrides.into_iter().flatten() {
            if let (Some(toml::Value::Table(base)), Some(keys)) =
                (merged.get_mut(section), keys.as_table())
            {
                base.extend(keys.iter().map(|(k, v)| (k.clone(), v.clone())));
            }
        }
        Config::from_table(merged, self.raw.clone(), &self.origin, Some(class))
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

/// Every `[classes.*]` table names a SOT class, overrides only [`CLASS_SECTIONS`], and only keys
/// its section has (a misspelt key would otherwise change nothing, silently).
fn check_class_tables(raw: &toml::Table, origin: &str) -> Result<()> {
    let bad = |message: String| Error::Config {
        origin: origin.to_string(),
        message,
    };
    let Some(classes) = raw.get("classes") else {
        return Ok(());
    };
    let classes = classes
        .as_table()
        .ok_or_else(|| bad("[classes] must be a table of class tables".into()))?;
    for (name, sections) in classes {
        let known = ObjectClass::SOT.map(|c| c.as_str());
        if !known.contains(&name.as_str()) {
            return Err(bad(format!(
                "[classes.{name}]: unknown class (known: {})",
                known.join(", ")
            )));
        }
        let sections = sections
            .as_table()
            .ok_or_else(|| bad(format!("[classes.{name}] must be a table of sections")))?;
        for (section, keys) in sections {
            let at = format!("[classes.{name}.{section}]");
            let (Some(keys), true) = (keys.as_table(), CLASS_SECTIONS.contains(&section.as_str()))
            else {
                return Err(bad(format!(
                    "{at}: a class may override only {}",
                    CLASS_SECTIONS.join(", ")
                )));
            };
            let base = raw.get(section).and_then(toml::Value::as_table);
            if let Some(key) = keys
                .keys()
                .find(|k| !base.is_some_and(|b| b.contains_key(*k)))
            {
                return Err(bad(format!("{at} {key}: [{section}] has no such key")));
            }
        }
    }
    Ok(())
}

pub use crate::tracker::cli_name;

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
    fn a_class_sees_its_overrides_and_the_base_elsewhere() {
        let base = Config::load(None).expect("embedded config");
        let bev = |c: &Config| c.bev.clone().expect("[bev]");
        let van = base.for_class(ObjectClass::Van).expect("Van");
        let car = base.for_class(ObjectClass::Car).expect("Car");
        assert_eq!(bev(&car), bev(&base));
        assert_ne!(bev(&van).search_extent_m, bev(&base).search_extent_m);
        assert_eq!(bev(&van).search_size_px, bev(&base).search_size_px);
        assert_eq!(van.object_class, Some(ObjectClass::Van));
        // Merging starts from the file each time: Van's overrides do not leak into Cyclist's.
        let cyclist = van.for_class(ObjectClass::Cyclist).expect("Cyclist");
        assert_eq!(bev(&cyclist).z_min_m, bev(&base).z_min_m);
    }

    #[test]
    fn class_tables_are_checked_by_name() {
        for (table, needle) in [
            (
                "[classes.Truck.bev]\nsearch_extent_m = 9.0\n",
                "unknown class",
            ),
            (
                "[classes.Car.tracker]\ncrop_scale = 1.5\n",
                "may override only",
            ),
            (
                "[classes.Car.bev]\nsearch_extent = 9.0\n",
                "[bev] has no such key",
            ),
        ] {
            let text = format!("{DEFAULT_CONFIG_TOML}\n{table}");
            let err = Config::from_toml(&text, "t.toml").unwrap_err().to_string();
            assert!(err.contains(needle) && err.contains("t.toml"), "{err}");
        }
        // A value its section would refuse is refused on load, naming the class.
        let text = format!("{DEFAULT_CONFIG_TOML}\n[classes.Car.bev]\nz_max_m = -5.0\n");
        let err = Config::from_toml(&text, "t.toml").unwrap_err().to_string();
        assert!(
            err.contains("class Car") && err.contains("z_max_m"),
            "{err}"
        );
    }

    #[test]
    fn unknown_key_is_rejected_with_origin() {
        let text = format!("{DEFAULT_CONFIG_TOML}\n[bogus]\nx = 1\n");
        let err = Config::from_toml(&text, "t.toml").unwrap_err().to_string();
        assert!(err.contains("t.toml"), "{err}");
    }
}
