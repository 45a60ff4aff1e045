//! The model sets of a models directory, one per tracked class: `DIR/<Class>/manifest.json`
//! (the bundled layout, `models/Car/`, `models/Pedestrian/`, ...), or one set for every class
//! when `DIR/manifest.json` itself exists (an export's own output directory).
//!
//! A session of a class without a set of its own is served by the default set (Car's where
//! there is one), configured as the class that set was trained for: the rasters a network was
//! trained on are part of the network.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::models::ModelBundle;
use crate::config::Config;
use crate::error::{Error, Result};
use crate::kitti::ObjectClass;

/// The verified model sets of one directory.
#[derive(Debug)]
pub struct ModelSets {
    dir: PathBuf,
    /// Each set with the class it serves, in [`ObjectClass::SOT`] order.
    sets: Vec<(ObjectClass, Arc<ModelBundle>)>,
    /// Index in `sets` of the set a class without its own runs on.
    fallback: usize,
}

impl ModelSets {
    /// Opens and verifies every set of `dir` ([`ModelBundle::open`] each).
    pub fn open(dir: &Path, config: &Config, intra_threads: usize) -> Result<ModelSets> {
        if dir.join("manifest.json").is_file() {
            let bundle = ModelBundle::open(dir, config, intra_threads)?;
            return Ok(ModelSets::single(dir, bundle));
        }
        let mut sets = Vec::new();
        for class in ObjectClass::SOT {
            let sub = dir.join(class.as_str());
            if !sub.join("manifest.json").is_file() {
                continue;
            }
            let bundle = ModelBundle::open(&sub, config, intra_threads)?;
            if bundle.class != class {
                return Err(Error::invalid_file(
                    &bundle.manifest.path,
                    format!(
                        "a {} model set in the directory of class {class} (move it to {})",
                        bundle.class,
                        dir.join(bundle.class.as_str()).display()
                    ),
                ));
            }
            sets.push((class, Arc::new(bundle)));
        }
        if sets.is_empty() {
            return Err(Error::invalid_file(
                dir,
                "no model set: expected manifest.json, or Car/, Van/, Pedestrian/ or \
                     Cyclist/ holding one (an export's --out directory)",
            ));
        }
        let fallback = sets
            .iter()
            .position(|(c, _)| *c == ObjectClass::Car)
            .unwrap_or(0);
        Ok(ModelSets {
            dir: dir.to_path_buf(),
            sets,
            fallback,
        })
    }

    /// One set serving every class.
    pub fn single(dir: &Path, bundle: ModelBundle) -> ModelSets {
        ModelSets {
            dir: dir.to_path_buf(),
            sets: vec![(bundle.class, Arc::new(bundle))],
            fallback: 0,
        }
    }

    /// The set a session of `class` runs on: its own, else the default set (also for a
    /// session that names no class).
    pub fn for_class(&self, class: Option<ObjectClass>) -> &Arc<ModelBundle> {
        &self.sets[self.index_for(class)].1
    }

    /// The position of [`ModelSets::for_class`]'s set among [`ModelSets::sets`].
    pub fn index_for(&self, class: Option<ObjectClass>) -> usize {
        class
            .and_then(|c| self.sets.iter().position(|(own, _)| *own == c))
            .unwrap_or(self.fallback)
    }

    /// The sets, each with the class it was trained for, in SOT order.
    pub fn sets(&self) -> impl Iterator<Item = &Arc<ModelBundle>> {
        self.sets.iter().map(|(_, b)| b)
    }

    /// Whether `class` has a set of its own (otherwise it borrows the default set).
    pub fn has_own(&self, class: ObjectClass) -> bool {
        self.sets.iter().any(|(c, _)| *c == class)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The default set: what a class without its own, or a session without a class, runs on.
    pub fn default_set(&self) -> &Arc<ModelBundle> {
        &self.sets[self.fallback].1
    }
}
