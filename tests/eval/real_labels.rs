//! The evaluator's frame bookkeeping on the real KITTI tracking labels (shared/, never copied
//! into the repo): the test split must give exactly the frame counts the published trackers
//! report (Car 6424, Pedestrian 6088, Van 1248, Cyclist 308; first frames included). The labels
//! come without point clouds, so every scan is the loader's one dummy point: only the counts
//! are meaningful here, not the scores.

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn labels_root() -> Option<PathBuf> {
    let root =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-tracking-labels");
    root.join("training/label_02").is_dir().then_some(root)
}

#[test]
fn test_split_frame_counts_match_the_published_protocol() {
    let Some(root) = labels_root() else {
        println!("skipped: ../shared/data/kitti-tracking-labels is absent");
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(["eval", "--data"])
        .arg(&root)
        .args([
            "--split",
            "test",
            "--class",
            "All",
            "--search",
            "exhaustive",
            "--candidates",
            "1",
            "--no-rect",
            "--threads",
            "2",
            "--out",
        ])
        .arg(out.path())
        .env("BEVTRACK_LOG", "error")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    let classes = &summary["classes"];
    for (class, frames) in [
        ("Car", 6424),
        ("Pedestrian", 6088),
        ("Van", 1248),
        ("Cyclist", 308),
        ("All", 6424 + 6088 + 1248 + 308),
    ] {
        assert_eq!(classes[class]["frames"], frames, "{class}");
    }
    let lines = std::fs::read_to_string(out.path().join("frames.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(lines, 6424 + 6088 + 1248 + 308);
    assert_eq!(summary["config"]["apply_rect"], false);
}
