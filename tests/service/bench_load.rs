//! Smoke test of `bevtrack bench load --spawn`: two sessions for one second against in-process
//! servers with batching on and off; the figures are printed, and only their presence and
//! sanity are checked (no timing assertions).

use std::process::Command;

use crate::support::shared_blocking;

#[test]
fn bench_load_spawn_prints_figures_for_both_batching_modes() {
    let _cores = shared_blocking();
    let out = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args([
            "bench",
            "load",
            "--spawn",
            "--sessions",
            "2",
            "--duration",
            "1",
            "--batching",
            "both",
            "--candidates",
            "16",
            "--frames",
            "5",
            "--in-process-frames",
            "4",
            "--workers",
            "1",
            "--pipeline",
            "1,2",
            "--alternate",
            "1",
        ])
        .env("BEVTRACK_LOG", "warn")
        .output()
        .expect("run the bevtrack binary");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    let modes = ["batching on (max batch 8)", "batching off (max batch 1)"];
    for (mode, pipeline) in modes.iter().flat_map(|m| [(m, 1), (m, 2)]) {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(mode) && l.contains(&format!("pipeline {pipeline}:")))
            .unwrap_or_else(|| panic!("no {mode} line of pipeline {pipeline} in\n{stdout}"));
        let fps: f64 = line
            .split("frames/s")
            .next()
            .and_then(|s| s.rsplit(':').next())
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert!(fps > 0.0, "{line}");
        assert!(line.contains("sessions   2"), "{line}");
        assert!(line.contains(" 0 in-band errors"), "{line}");
    }
    assert!(stdout.contains("in-process step"), "{stdout}");
    // Where the round trip goes on the server's side, once per measurement.
    let stages = stdout
        .lines()
        .filter(|l| l.contains("server side, mean ms a frame: decode"))
        .count();
    assert_eq!(stages, 4, "{stdout}");
    // One alternating round (batching off only): the in-process step, then one stream at
    // each depth, and a median line per depth.
    let round = stdout
        .lines()
        .find(|l| l.starts_with("alternating round 1:"))
        .unwrap_or_else(|| panic!("no alternating round in\n{stdout}"));
    assert!(
        round.contains("pipeline 1:") && round.contains("pipeline 2:"),
        "{round}"
    );
    for pipeline in [1, 2] {
        let median = format!("alternating, 1 rounds: 1 stream, pipeline {pipeline} = ");
        assert!(stdout.contains(&median), "no `{median}` in\n{stdout}");
    }
}

#[test]
fn bench_load_needs_a_server_or_spawn() {
    let _cores = shared_blocking();
    let out = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(["bench", "load", "--duration", "1"])
        .output()
        .expect("run the bevtrack binary");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--server") && stderr.contains("--spawn"),
        "{stderr}"
    );
}
