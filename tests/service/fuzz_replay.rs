//! The fuzz corpora of the service's request decoding (Track stream messages, REST bodies),
//! replayed through the fuzz harnesses themselves (fuzz/harness.rs) on the stable toolchain:
//! every input the fuzzer kept, and every crash fixed, must still decode, validate and track
//! without a panic or a server error.

use std::path::Path;

#[allow(dead_code)]
#[path = "../../fuzz/harness.rs"]
mod harness;

fn corpus() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus"))
}

#[test]
fn fuzz_corpus_track_request() {
    harness::replay(corpus(), "track_request", harness::track_request);
}

#[test]
fn fuzz_corpus_rest_body() {
    harness::replay(corpus(), "rest_body", harness::rest_body);
}

#[test]
fn fuzz_corpus_track_frame_request() {
    harness::replay(
        corpus(),
        "track_frame_request",
        harness::track_frame_request,
    );
}

#[test]
fn fuzz_corpus_create_session_request() {
    harness::replay(
        corpus(),
        "create_session_request",
        harness::create_session_request,
    );
}
