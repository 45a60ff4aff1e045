//! The learned side: ONNX Runtime on the fixture model, the BEV rasters' parity with the Python
//! definition, the exported graphs against their golden outputs, and the learned tracker. The
//! model-directory tests skip without an exported model.

#[path = "../common/learned.rs"]
mod learned_support;

mod bev_parity;
mod golden;
mod infer_ort;
mod real;
mod tracker;
