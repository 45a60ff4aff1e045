//! The fuzz corpora of the service's request decoding, replayed through the fuzz harnesses
//! themselves (fuzz/harness.rs) on the stable toolchain: every input the fuzzer kept, and every
//! crash fixed, must still decode, validate and track without a panic or a server error.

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
