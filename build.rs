//! Generates the gRPC code of `proto/bevtrack/v1/tracker.proto` with a pure-Rust protobuf
//! compiler (protox), so building needs no system `protoc`, and writes the descriptor set that
//! the reflection service serves.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "proto/bevtrack/v1/tracker.proto";
    println!("cargo:rerun-if-changed={proto}");
    println!("cargo:rerun-if-changed=build.rs");
    let fds = protox::compile([proto], ["proto"])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("bevtrack_v1_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure()
        // Parse failures are the sender's error (src/server/codec.rs).
        .codec_path("crate::server::codec::TrackerCodec")
        // A frame's points as `Bytes`: a client that sends one frame to several sessions (the
        // load benchmark, fleet evaluation) shares it instead of copying 1.9 MB each time.
        .bytes(".bevtrack.v1.PointCloud.data")
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}
