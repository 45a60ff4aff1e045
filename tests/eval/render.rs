//! Pictures of tracks through the real binary: `eval --render-worst` on simulated data records
//! the top candidates, draws the worst tracklet (PNG frames, GIF, MCAP) and links it from
//! summary.md; `bevtrack render` draws the same pictures from the finished results.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use bevtrack::eval::FrameRecord;
use bevtrack::eval::report::read_frames;
use bevtrack::picture::colour;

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

/// The palette indices of a PNG the renderer wrote.
fn indices(path: &Path) -> (u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(path).expect("png"),
    ));
    let mut reader = decoder.read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut buf).expect("png frame");
    assert_eq!(info.color_type, png::ColorType::Indexed);
    (info.width, buf)
}

fn gif_frames(path: &Path) -> usize {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::Indexed);
    let mut decoder = options
        .read_info(std::fs::File::open(path).expect("gif"))
        .expect("gif header");
    let mut n = 0;
    while decoder.read_next_frame().expect("gif frame").is_some() {
        n += 1;
    }
    n
}

fn mcap_topics(path: &Path) -> BTreeMap<String, usize> {
    let bytes = std::fs::read(path).expect("mcap");
    let mut counts = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap stream") {
        *counts
            .entry(m.expect("message").channel.topic.clone())
            .or_insert(0) += 1;
    }
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("a summary section");
    let total: usize = counts.values().sum();
    assert_eq!(
        summary.stats.expect("statistics").message_count as usize,
        total
    );
    counts
}

#[test]
fn eval_renders_the_worst_tracklet_and_render_draws_the_same_from_the_results() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_str().expect("utf-8 path").to_string();
    let (data, results, pictures) = (
        dir.path().join("data"),
        dir.path().join("results"),
        dir.path().join("pictures"),
    );
    bevtrack(&["simulate", "--preset", "tiny", "--out", &s(&data)]);
    bevtrack(&[
        "eval",
        "--data",
        &s(&data),
        "--class",
        "Car",
        "--candidates",
        "32",
        "--max-tracklets",
        "3",
        "--render-worst",
        "1",
        "--out",
        &s(&results),
    ]);

    // The records carry the 8 best candidates of each tracked frame, best first.
    let records = read_frames(&results.join("frames.jsonl")).expect("frames");
    for r in records.iter().filter(|r| r.score.is_some()) {
        let top = r.top_candidates.as_ref().expect("top candidates recorded");
        assert_eq!(top.len(), 8);
        assert!(top.windows(2).all(|w| w[0].score >= w[1].score));
        assert_eq!(
            Some(top[0].score),
            r.score,
            "the best candidate is the chosen one"
        );
    }

    // The worst tracklet (lowest mean IoU) is drawn and linked.
    let mean =
        |frames: &[&FrameRecord]| frames.iter().map(|r| r.iou3d).sum::<f64>() / frames.len() as f64;
    let mut by: BTreeMap<(u32, i64), Vec<&FrameRecord>> = BTreeMap::new();
    for r in &records {
        by.entry((r.scene, r.track_id)).or_default().push(r);
    }
    let (&(scene, track), frames) = by
        .iter()
        .min_by(|a, b| mean(a.1).total_cmp(&mean(b.1)))
        .expect("tracklets");
    let name = format!("{scene:04}-{track}");
    let md = std::fs::read_to_string(results.join("summary.md")).expect("summary.md");
    assert!(md.contains("## Worst tracklets"), "{md}");
    assert!(md.contains(&format!("(renders/{name}/track.gif)")), "{md}");
    let drawn = results.join("renders").join(&name);
    let pngs = std::fs::read_dir(&drawn)
        .expect("renders")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "png"))
        })
        .count();
    assert_eq!(pngs, frames.len());
    assert_eq!(gif_frames(&drawn.join("track.gif")), frames.len());
    let topics = mcap_topics(&drawn.join("track.mcap"));
    assert_eq!(topics.len(), 3, "{topics:?}");
    assert!(topics.values().all(|&n| n == frames.len()), "{topics:?}");

    // A tracked frame shows points, the ground truth, the prediction and candidates.
    let tracked = frames
        .iter()
        .find(|r| r.score.is_some())
        .expect("a tracked frame");
    let (width, px) = indices(&drawn.join(format!("frame_{:06}.png", tracked.frame)));
    assert_eq!(width, 480);
    let count = |lo: u8, n: u8| px.iter().filter(|&&p| p >= lo && p < lo + n).count();
    assert!(count(colour::POINTS, colour::POINT_LEVELS) > 50);
    assert!(count(colour::GROUND_TRUTH, 1) > 20 && count(colour::PREDICTION, 1) > 20);
    assert!(count(colour::CANDIDATES, colour::CANDIDATE_LEVELS) > 20);

    // `bevtrack render` of that tracklet from the results draws the same pictures.
    bevtrack(&[
        "render",
        "--data",
        &s(&data),
        "--results",
        &s(&results),
        "--out",
        &s(&pictures),
        "--tracklet",
        &format!("{scene}:{track}"),
    ]);
    let again = pictures.join(&name);
    assert_eq!(
        std::fs::read(again.join("track.gif")).expect("gif"),
        std::fs::read(drawn.join("track.gif")).expect("gif")
    );
    assert_eq!(std::fs::read_dir(&pictures).expect("out").count(), 1);
    let missing = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args([
            "render",
            "--data",
            &s(&data),
            "--results",
            &s(&results),
            "--out",
            &s(&pictures),
        ])
        .args(["--tracklet", "99:99"])
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(
        !missing.status.success() && stderr.contains("no tracklet 99:99"),
        "{stderr}"
    );
}
