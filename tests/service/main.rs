//! The tracking service: gRPC and HTTP against real servers on port 0, lifecycle under load,
//! the learned tracker served, fleet evaluation, the load bench, and the deploy files.

// The learned tests here and in the `learned` binary find the exported models the same way.
#[path = "../common/learned.rs"]
mod learned_support;
mod support;

mod bench_load;
mod deploy_manifests;
mod failover;
mod fleet_eval;
mod fuzz_replay;
mod grpc;
mod hardening;
mod http;
mod learned;
mod lifecycle;
mod live_page;
mod lost;
mod security;
mod share;
mod targets;
