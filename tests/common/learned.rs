//! Where the exported models are, skipping cleanly without: for the model-directory tests of the
//! `learned` and `service` binaries, which both use every helper here.

use std::path::{Path, PathBuf};

use bevtrack::config::Config;
use bevtrack::learned::{ModelBundle, default_models_dir};

/// The Car model set (BEVTRACK_MODELS when it is one set, else its `Car/`, else
/// `<repo>/models/Car`), or None with a note when there is none (CI without an exported model).
pub fn models_dir(test: &str) -> Option<PathBuf> {
    let root = default_models_dir();
    let found = [root.clone(), root.join("Car")]
        .into_iter()
        .find(|d| d.join("manifest.json").is_file());
    if found.is_none() {
        println!(
            "note: {test} skipped, no manifest.json in {} or its Car/ (set BEVTRACK_MODELS to an exported model directory)",
            root.display()
        );
    }
    found
}

/// Every model set of the model directory: itself when it is one set, else each `<Class>/`
/// holding a manifest.
pub fn model_set_dirs() -> Vec<PathBuf> {
    let root = default_models_dir();
    if root.join("manifest.json").is_file() {
        return vec![root];
    }
    bevtrack::kitti::ObjectClass::SOT
        .iter()
        .map(|c| root.join(c.as_str()))
        .filter(|d| d.join("manifest.json").is_file())
        .collect()
}

pub fn config() -> Config {
    Config::load(None).expect("embedded config")
}

pub fn bundle(dir: &Path) -> ModelBundle {
    ModelBundle::open(dir, &config(), 1).expect("the model directory verifies")
}
