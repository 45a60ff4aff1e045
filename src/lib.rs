//! bevtrack: 3D single-object tracking in LIDAR point clouds with Bird Eye View proposals
//! (Zarzar, Giancola, Ghanem, BMVC 2019), with the data, evaluation and baselines around it.
//!
//! - [`bev`]: bird-eye-view rasters of the learned tracker (mirror of training/bevtrack_train/bev.py).
//! - [`geometry`]: boxes, transforms, IoU.
//! - [`kitti`]: KITTI tracking files (velodyne, label_02, calib), tracklets and splits.
//! - [`sim`]: the HDL-64E scene simulator that writes KITTI tracking data.
//! - [`tracker`]: the per-frame tracking step with pluggable proposal generators and scorers.
//! - [`infer`]: ONNX Runtime sessions with signature-checked models.
//! - [`learned`]: the learned parts (BEV RPN proposals, 3D Siamese scorer) on ONNX Runtime.
//! - [`compose`]: builds a tracker from its options and a model set.
//! - [`bench`]: latency measurements that print figures.
//! - [`eval`]: one-pass evaluation, Success/Precision, reports.
//! - [`server`]: the tracking service (gRPC streaming sessions + HTTP).
//! - [`fleet`]: clients that drive many sessions at once (fleet evaluation, load benchmark).

pub mod bench;
pub mod bev;
pub mod cli;
pub mod compose;
pub mod config;
pub mod error;
pub mod eval;
pub mod fleet;
pub mod geometry;
pub mod infer;
pub mod kitti;
pub mod learned;
pub mod picture;
pub mod recording;
pub mod scan;
pub mod sequence;
pub mod server;
pub mod sim;
pub mod stats;
pub mod tracker;

pub use error::{Error, Result};

#[cfg(test)]
mod layering;
