//! The data side: KITTI readers and writers, the simulator's output, and the statistics on real
//! scans. One test binary (each links the whole crate); the real-data tests skip without
//! ../shared.

mod fuzz_replay;
mod kitti_bad_input;
mod kitti_real;
mod scan_files;
mod sim_dataset;
mod sim_kitti_layout;
mod sim_labels;
mod sim_objects;
mod sim_variety;
mod stats_real;
