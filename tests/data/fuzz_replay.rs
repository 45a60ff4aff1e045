//! The fuzz corpora of the KITTI readers and the model manifest, replayed through the fuzz
//! harnesses themselves (fuzz/harness.rs) on the stable toolchain: every input the fuzzer kept,
//! and every crash fixed, must still run without a panic.

use std::path::Path;

#[allow(dead_code)]
#[path = "../../fuzz/harness.rs"]
mod harness;

fn corpus() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus"))
}

#[test]
fn fuzz_corpus_kitti_label() {
    harness::replay(corpus(), "kitti_label", harness::kitti_label);
}

#[test]
fn fuzz_corpus_kitti_calib() {
    harness::replay(corpus(), "kitti_calib", harness::kitti_calib);
}

#[test]
fn fuzz_corpus_kitti_velodyne() {
    harness::replay(corpus(), "kitti_velodyne", harness::kitti_velodyne);
}

#[test]
fn fuzz_corpus_model_manifest() {
    harness::replay(corpus(), "model_manifest", harness::model_manifest);
}
