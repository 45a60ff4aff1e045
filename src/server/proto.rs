//! Code generated from `proto/bevtrack/v1/tracker.proto` (see build.rs).

#![allow(clippy::all, clippy::pedantic, missing_docs)]

tonic::include_proto!("bevtrack.v1");

/// The encoded FileDescriptorSet served by gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/bevtrack_v1_descriptor.bin"));
