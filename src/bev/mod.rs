//! Bird-eye-view rasters of the learned tracker, the Rust mirror of
//! `training/bevtrack_train/bev.py` (whose module docstring is the specification). Parity with
//! the Python side is proven by `tests/learned/bev_parity.rs` against
//! `tests/fixtures/bev_cases.json`.

pub mod config;
pub mod raster;

pub use config::BevConfig;
pub use raster::{model_bev, rasterise, search_bev, to_canonical_xyz};
