//! The classical tracker: its parts, whole tracks on synthetic scenes, real KITTI scans, and the
//! ignored step-cost measurement.

mod end_to_end;
mod lost;
mod own_scans;
mod parts;
mod real;
mod snapshot;
mod speed;
