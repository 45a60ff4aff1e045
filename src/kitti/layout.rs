//! Where KITTI tracking keeps each file, relative to a data set root that contains `training/`.

use std::path::{Path, PathBuf};

pub fn training(root: &Path) -> PathBuf {
    root.join("training")
}

pub fn velodyne_path(root: &Path, scene: u32, frame: u32) -> PathBuf {
    training(root)
        .join("velodyne")
        .join(format!("{scene:04}"))
        .join(format!("{frame:06}.bin"))
}

pub fn label_dir(root: &Path) -> PathBuf {
    training(root).join("label_02")
}

pub fn label_path(root: &Path, scene: u32) -> PathBuf {
    label_dir(root).join(format!("{scene:04}.txt"))
}

pub fn calib_path(root: &Path, scene: u32) -> PathBuf {
    training(root).join("calib").join(format!("{scene:04}.txt"))
}
