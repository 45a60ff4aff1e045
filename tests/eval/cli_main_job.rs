//! The main job end to end through the real binary: `simulate --preset tiny` then
//! `eval --search kalman --candidates 147` writes every promised file with real numbers.

use std::path::Path;
use std::process::Command;

fn bevtrack(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(args)
        .output()
        .expect("runs the bevtrack binary");
    assert!(
        out.status.success(),
        "bevtrack {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn simulate_tiny_then_eval_kalman_writes_the_results() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let results = dir.path().join("results");
    let data_s = data.to_str().expect("utf-8 path");
    let results_s = results.to_str().expect("utf-8 path");
    bevtrack(&["simulate", "--preset", "tiny", "--out", data_s]);
    assert!(data.join("training/label_02/0019.txt").is_file());
    bevtrack(&[
        "eval",
        "--data",
        data_s,
        "--split",
        "test",
        "--class",
        "Car",
        "--search",
        "kalman",
        "--candidates",
        "147",
        "--best-proposal",
        "--out",
        results_s,
    ]);
    for f in [
        "frames.jsonl",
        "summary.json",
        "summary.md",
        "success.svg",
        "precision.svg",
    ] {
        assert!(results.join(f).is_file(), "{f} missing");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(results.join("summary.json")).expect("read"))
            .expect("json");
    let car = &summary["classes"]["Car"];
    let frames = car["frames"].as_u64().expect("frames");
    let lines = std::fs::read_to_string(results.join("frames.jsonl"))
        .expect("read")
        .lines()
        .count() as u64;
    assert_eq!(frames, lines);
    let (success, precision) = (
        car["success"].as_f64().expect("success"),
        car["precision"].as_f64().expect("precision"),
    );
    let best = car["best_proposal"]["success"]
        .as_f64()
        .expect("best proposal");
    // First frames alone put Success above 2.5; the best proposal bounds the tracker's choice.
    assert!(
        success > 2.5 && success <= 100.0 && precision > 0.0,
        "{success} / {precision}"
    );
    assert!(
        best >= success - 1e-9,
        "best proposal {best} below the tracker {success}"
    );
    assert!(
        summary["data_fingerprint"]
            .as_str()
            .is_some_and(|s| s.len() == 64)
    );
    assert!(Path::new(&results.join("summary.md")).exists());
}
