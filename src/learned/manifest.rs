//! `manifest.json` of an exported model directory (training/bevtrack_train/export.py): what each
//! graph file is, its checksum and signature, its golden vectors, and the configuration the
//! model was trained with, which must agree with ours where the serving arithmetic depends on it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use sha2::{Digest, Sha256};

use super::config::LearnedConfig;
use crate::error::{Error, Result};
use crate::infer::TensorSpec;
use crate::kitti::ObjectClass;

/// One exported graph.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct GraphEntry {
    /// File name, relative to the model directory.
    pub file: String,
    pub sha256: String,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
    /// `.npy` files (relative to the directory), one per input / output, in signature order.
    pub golden_inputs: Vec<String>,
    pub golden_outputs: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub graphs: BTreeMap<String, GraphEntry>,
    /// The configuration snapshot of the export (`[siamese3d] points` as trained).
    pub config: serde_json::Value,
    /// The training run's settings (`class`, width, seeds, data, ...); absent for untrained
    /// pipeline exports.
    #[serde(default)]
    pub training: Option<serde_json::Value>,
    #[serde(skip)]
    pub path: PathBuf,
}

/// The keys whose exported value must equal ours: the rasters and anchors the network was
/// trained on, and the crop of the shapes it learned to compare.
const AGREEING_KEYS: [(&str, &str); 12] = [
    ("bev", "vertical_slices"),
    ("bev", "z_min_m"),
    ("bev", "z_max_m"),
    ("bev", "search_size_px"),
    ("bev", "search_extent_m"),
    ("bev", "model_size_px"),
    ("bev", "density_log_norm"),
    ("rpn", "score_size"),
    ("rpn", "anchor_count"),
    ("rpn", "stride_px"),
    ("rpn", "anchor_yaw_half_range_deg"),
    ("tracker", "crop_scale"),
];

fn our_value(config: &LearnedConfig, section: &str, key: &str) -> Option<f64> {
    let b = &config.bev;
    let r = &config.rpn;
    Some(match (section, key) {
        ("bev", "vertical_slices") => b.vertical_slices as f64,
        ("bev", "z_min_m") => b.z_min_m,
        ("bev", "z_max_m") => b.z_max_m,
        ("bev", "search_size_px") => b.search_size_px as f64,
        ("bev", "search_extent_m") => b.search_extent_m,
        ("bev", "model_size_px") => b.model_size_px as f64,
        ("bev", "density_log_norm") => b.density_log_norm,
        ("rpn", "score_size") => r.score_size as f64,
        ("rpn", "anchor_count") => r.anchor_count as f64,
        ("rpn", "stride_px") => r.stride_px as f64,
        ("rpn", "anchor_yaw_half_range_deg") => r.anchor_yaw_half_range_deg,
        ("tracker", "crop_scale") => config.crop_scale,
        _ => return None,
    })
}

/// The most points per shape a manifest may declare (`config.siamese3d.points`; the paper uses
/// 2,048): the tracker allocates that many per candidate and frame.
pub const MAX_TRAINED_POINTS: usize = 65_536;

/// The lowercase hex sha256 of a file.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl Manifest {
    /// Reads `dir/manifest.json`; every problem names the file and what is wrong.
    pub fn read(dir: &Path) -> Result<Manifest> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        Manifest::parse(&text, path)
    }

    /// Parses the text of a manifest as [`Manifest::read`] does; `path` is where it lives (graph
    /// files are found beside it) and names it in errors.
    pub fn parse(text: &str, path: PathBuf) -> Result<Manifest> {
        let mut manifest: Manifest = serde_json::from_str(text)
            .map_err(|e| Error::parse(&path, e.line(), format!("not a model manifest: {e}")))?;
        manifest.path = path;
        if manifest.format != 1 {
            return Err(Error::invalid_file(
                &manifest.path,
                format!("format {} (this build reads format 1)", manifest.format),
            ));
        }
        Ok(manifest)
    }

    pub fn dir(&self) -> &Path {
        self.path.parent().unwrap_or(Path::new("."))
    }

    pub fn graph(&self, name: &str) -> Result<&GraphEntry> {
        self.graphs.get(name).ok_or_else(|| {
            Error::invalid_file(
                &self.path,
                format!(
                    "no graph \"{name}\" (it lists {:?})",
                    self.graphs.keys().collect::<Vec<_>>()
                ),
            )
        })
    }

    /// A config value of the export, e.g. `("siamese3d", "points")`.
    pub fn config_value(&self, section: &str, key: &str) -> Option<&serde_json::Value> {
        self.config.get(section)?.get(key)
    }

    /// The PointNet input size the model was trained with (`config.siamese3d.points`), at most
    /// [`MAX_TRAINED_POINTS`]: every candidate of every frame is resampled to this many points.
    pub fn trained_points(&self) -> Result<usize> {
        let n = self
            .config_value("siamese3d", "points")
            .and_then(serde_json::Value::as_u64)
            .filter(|&n| n > 0)
            .ok_or_else(|| {
                Error::invalid_file(
                    &self.path,
                    "config.siamese3d.points is missing or not a positive integer",
                )
            })?;
        if n > MAX_TRAINED_POINTS as u64 {
            return Err(Error::invalid_file(
                &self.path,
                format!(
                    "config.siamese3d.points = {n} is more than the {MAX_TRAINED_POINTS} points a shape may have"
                ),
            ));
        }
        Ok(n as usize)
    }

    /// The class the graphs were trained for (`training.class`); None when the manifest does
    /// not say (an untrained export). A class outside the four tracked ones is an error.
    pub fn trained_class(&self) -> Result<Option<ObjectClass>> {
        let Some(name) = self.training.as_ref().and_then(|t| t.get("class")) else {
            return Ok(None);
        };
        let bad =
            |why: &str| Error::invalid_file(&self.path, format!("training.class {name}: {why}"));
        let class: ObjectClass = name
            .as_str()
            .ok_or_else(|| bad("not a string"))?
            .parse()
            .map_err(|e: String| bad(&e))?;
        if !ObjectClass::SOT.contains(&class) {
            return Err(bad(
                "not one of the tracked classes Car, Pedestrian, Van, Cyclist",
            ));
        }
        Ok(Some(class))
    }

    /// Rejects an export whose rasters, anchors or crops differ from ours, naming the key and
    /// both values.
    pub fn check_config(&self, ours: &LearnedConfig) -> Result<()> {
        for (section, key) in AGREEING_KEYS {
            let theirs = self
                .config_value(section, key)
                .and_then(serde_json::Value::as_f64)
                .ok_or_else(|| {
                    Error::invalid_file(
                        &self.path,
                        format!("config.{section}.{key} is missing or not a number"),
                    )
                })?;
            let Some(mine) = our_value(ours, section, key) else {
                continue;
            };
            if theirs != mine {
                return Err(Error::Config {
                    origin: self.path.display().to_string(),
                    message: format!(
                        "the model was exported with [{section}] {key} = {theirs}, our configuration has {mine}"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Reads a graph's file and checks it against the manifest's sha256.
    pub fn read_verified(&self, name: &str) -> Result<(PathBuf, Vec<u8>)> {
        let entry = self.graph(name)?;
        let path = self.dir().join(&entry.file);
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let actual = sha256_hex(&bytes);
        if !actual.eq_ignore_ascii_case(&entry.sha256) {
            return Err(Error::invalid_file(
                &path,
                format!(
                    "sha256 {actual} differs from {} listed in {} (a modified or partly copied file)",
                    entry.sha256,
                    self.path.display()
                ),
            ));
        }
        Ok((path, bytes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_points(points: &str) -> Manifest {
        let text = format!(
            r#"{{"format": 1, "graphs": {{}}, "config": {{"siamese3d": {{"points": {points}}}}}}}"#
        );
        Manifest::parse(&text, PathBuf::from("m/manifest.json")).expect("parses")
    }

    #[test]
    fn the_trained_class_is_one_of_the_tracked_four() {
        let with = |training: &str| {
            let text = format!(r#"{{"format": 1, "graphs": {{}}, "config": {{}}{training}}}"#);
            Manifest::parse(&text, PathBuf::from("m/manifest.json")).expect("parses")
        };
        assert_eq!(with("").trained_class().expect("no class"), None);
        let van = with(r#", "training": {"class": "Van"}"#);
        assert_eq!(van.trained_class().expect("Van"), Some(ObjectClass::Van));
        for bad in [
            r#"{"class": "Tram"}"#,
            r#"{"class": "Bus"}"#,
            r#"{"class": 3}"#,
        ] {
            let e = with(&format!(r#", "training": {bad}"#))
                .trained_class()
                .expect_err(bad)
                .to_string();
            assert!(
                e.contains("m/manifest.json") && e.contains("training.class"),
                "{e}"
            );
        }
    }

    #[test]
    fn trained_points_are_positive_and_capped() {
        assert_eq!(with_points("512").trained_points().expect("512"), 512);
        let max = MAX_TRAINED_POINTS.to_string();
        assert!(with_points(&max).trained_points().is_ok());
        for bad in ["0", "-3", "1.5", "\"512\""] {
            let e = with_points(bad).trained_points().unwrap_err().to_string();
            assert!(
                e.contains("m/manifest.json") && e.contains("positive"),
                "{e}"
            );
        }
        let e = with_points("1000000000000")
            .trained_points()
            .unwrap_err()
            .to_string();
        assert!(e.contains("1000000000000") && e.contains("65536"), "{e}");
    }

    #[test]
    fn parse_errors_name_the_file_and_line() {
        let e = Manifest::parse("{\n\"format\": 1,\n}", PathBuf::from("m/manifest.json"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("m/manifest.json:3:"), "{e}");
        let e = Manifest::parse(
            r#"{"format": 2, "graphs": {}, "config": {}}"#,
            PathBuf::from("m/manifest.json"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("format 2"), "{e}");
    }
}
