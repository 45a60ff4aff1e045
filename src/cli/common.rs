//! Arguments, parsing and provenance shared by several subcommands.

use std::path::PathBuf;

use anyhow::Context;

use crate::config::Config;
use crate::kitti::{ClassFilter, Dataset};
use crate::learned::default_models_dir;
use crate::tracker::{Aggregation, ReacquireMode, ScorerKind, SearchKind, TrackerOptions};

/// How a client command reaches `bevtrack serve` instances.
#[derive(Debug, clap::Args)]
pub struct AccessArgs {
    /// The servers' API key (sent as `authorization: Bearer <key>`).
    #[arg(long, env = "BEVTRACK_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// For https:// servers: the CA certificate (PEM) that signed theirs, trusted beside the
    /// system's roots (a server started with a self-signed --tls-cert: that file).
    #[arg(long, value_name = "PEM")]
    pub tls_ca: Option<PathBuf>,
}

impl AccessArgs {
    pub fn access(&self) -> crate::fleet::Access {
        crate::fleet::Access {
            api_key: self.api_key.clone(),
            tls_ca: self.tls_ca.clone(),
        }
    }
}

/// The data set a command reads: its root, the split and how label boxes are placed.
#[derive(Debug, clap::Args)]
pub struct DataArgs {
    /// Data set root (the folder that holds `training/`).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Split: train, val (valid), test; any other name takes every scene (as the published
    /// loaders do).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Drop R_rect when placing label boxes, as every published tracker does
    /// (docs/protocol.md#rectification-and-leaderboard-parity), for numbers comparable with
    /// theirs. By default it is applied (geometrically right).
    #[arg(long = "no-rect", action = clap::ArgAction::SetFalse)]
    pub apply_rect: bool,
}

impl DataArgs {
    /// The data set and the scenes of the split.
    pub fn open(&self, config: &Config) -> anyhow::Result<(Dataset, Vec<u32>)> {
        let dataset = Dataset::open(&self.data, self.apply_rect)
            .with_context(|| format!("cannot open --data {}", self.data.display()))?;
        let scenes = config.splits.scenes(&self.split, dataset.scenes());
        Ok((dataset, scenes))
    }
}

/// Where a command's learned models come from and how many threads each tracker's ONNX Runtime
/// sessions get.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// Model directory: one set per class (`Car/`, `Van/`, ...; each tracklet runs on its
    /// class's set, or Car's) or one exported set for all (default: BEVTRACK_MODELS, else
    /// `models/` of the source tree).
    #[arg(long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// ONNX Runtime intra-op threads per tracker (default: max(1, cores / --threads)).
    #[arg(long, value_name = "N")]
    pub intra_threads: Option<usize>,
}

impl ModelArgs {
    pub fn dir(&self) -> PathBuf {
        self.models.clone().unwrap_or_else(default_models_dir)
    }

    /// `--intra-threads`, else the cores shared among `trackers` running side by side.
    pub fn intra_threads(&self, trackers: usize) -> usize {
        self.intra_threads
            .unwrap_or_else(|| crate::compose::intra_threads(trackers))
    }
}

/// The tracker's options, as `eval` and `track` take them.
#[derive(Debug, Clone, clap::Args)]
pub struct TrackerArgs {
    /// Candidate search: SC3D's exhaustive grid, SC3D's "Kalman" sampler, a particle filter, or
    /// the learned BEV RPN's top candidates.
    #[arg(long, value_enum, default_value = "kalman")]
    pub search: SearchKind,
    /// Candidates per frame (the paper's RPN setting: 16).
    #[arg(long, default_value_t = 147)]
    pub candidates: usize,
    /// Candidate scorer: the Chamfer distance, or the learned 3D Siamese PointNet.
    #[arg(long, value_enum, default_value = "chamfer")]
    pub scorer: ScorerKind,
    /// Which previous shapes make the model.
    #[arg(long, value_enum, default_value = "all")]
    pub aggregation: Aggregation,
}

impl TrackerArgs {
    pub fn options(&self) -> TrackerOptions {
        TrackerOptions {
            search: self.search,
            candidates: self.candidates,
            aggregation: self.aggregation,
            scorer: self.scorer,
        }
    }
}

/// Whether and how a command's trackers judge their steps (docs/lost.md).
#[derive(Debug, Clone, clap::Args)]
pub struct LostArgs {
    /// While a track is LOST: search as usual (off), run the generator over a grid of tiles
    /// around the predicted box (tiles), or score a coarse grid of boxes there (scan). Default:
    /// `[lost] reacquire` of the configuration.
    #[arg(long, value_enum, value_name = "MODE")]
    pub reacquire: Option<ReacquireMode>,
    /// Judge no step: no confidence, no LOST state, no re-acquisition (the paper's tracker).
    #[arg(long, conflicts_with = "reacquire")]
    pub no_lost: bool,
}

impl LostArgs {
    /// `--reacquire`, else the configuration's.
    pub fn mode(&self, config: &Config) -> ReacquireMode {
        self.reacquire.unwrap_or(config.lost.reacquire)
    }
}

/// The classes `--class` takes: the four SOT benchmark classes and their union.
pub const CLASS_CHOICES: [&str; 5] = ["Car", "Van", "Pedestrian", "Cyclist", "All"];

/// `--class`: only the benchmark's names, so a typo is an error listing them instead of an
/// empty evaluation.
pub fn parse_class(s: &str) -> Result<ClassFilter, String> {
    if !CLASS_CHOICES.contains(&s) {
        return Err(format!(
            "unknown class '{s}' (expected one of {})",
            CLASS_CHOICES.join(", ")
        ));
    }
    s.parse()
}

/// The command line as typed, each argument quoted when it needs it, so a saved result says how
/// to reproduce it.
pub fn command_line() -> String {
    std::env::args()
        .map(|a| {
            if a.is_empty() || a.contains(|c: char| c.is_whitespace() || c == '\'' || c == '"') {
                format!("'{}'", a.replace('\'', r"'\''"))
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kitti::ObjectClass;

    #[test]
    fn class_choices_parse_and_others_are_rejected_with_the_list() {
        assert_eq!(parse_class("Van"), Ok(ClassFilter::Only(ObjectClass::Van)));
        assert_eq!(parse_class("All"), Ok(ClassFilter::All));
        let err = parse_class("Truck").unwrap_err();
        assert!(err.contains("Truck") && err.contains("Pedestrian"), "{err}");
        assert!(parse_class("car").is_err());
    }
}
