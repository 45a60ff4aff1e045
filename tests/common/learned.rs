//! Where the exported models are, skipping cleanly without: for the model-directory tests of the
//! `learned` and `service` binaries, which both use every helper here.

use std::path::{Path, PathBuf};

use bevtrack::config::Config;
use bevtrack::learned::{ModelBundle, default_models_dir};

/// The model directory (BEVTRACK_MODELS, else `<repo>/models`), or None with a note when it
/// holds no manifest.json (CI without an exported model).
pub fn models_dir(test: &str) -> Option<PathBuf> {
    let dir = default_models_dir();
    if dir.join("manifest.json").is_file() {
        Some(dir)
    } else {
        println!(
            "note: {test} skipped, no manifest.json in {} (set BEVTRACK_MODELS to an exported model directory)",
            dir.display()
        );
        None
    }
}

pub fn config() -> Config {
    Config::load(None).expect("embedded config")
}

pub fn bundle(dir: &Path) -> ModelBundle {
    ModelBundle::open(dir, &config(), 1).expect("the model directory verifies")
}
