//! KITTI tracking files: `velodyne/SSSS/FFFFFF.bin`, `label_02/SSSS.txt`, `calib/SSSS.txt`, the
//! tracklets the SOT protocol extracts from them, and the data set that ties them together. Real
//! KITTI and the simulator's output go through exactly this code.

mod calib;
mod class;
mod dataset;
mod format;
mod label;
pub mod layout;
mod velodyne;

pub use calib::Calib;
pub use class::{ClassFilter, ObjectClass};
pub use dataset::{Dataset, Tracklet, TrackletFrame};
pub use format::c_exp;
pub use label::{
    LabelRow, parse_detection_label_text, parse_label_text, read_detection_label_file,
    read_label_file, write_label_file,
};
pub use velodyne::{parse_velodyne, read_velodyne, write_velodyne};
