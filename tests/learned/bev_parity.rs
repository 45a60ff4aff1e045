//! Parity of the Rust BEV rasters with the Python definition (training/bevtrack_train/bev.py):
//! replays tests/fixtures/bev_cases.json, written by `python -m bevtrack_train.parity`.
//! Regenerate the fixture after changing either side; training/tests/test_parity.py checks that
//! it still equals the Python output.

use std::path::Path;

use bevtrack::bev::{BevConfig, model_bev, search_bev};
use bevtrack::config::Config;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::tracker::crop_canonical;
use serde::Deserialize;

const TOLERANCE: f32 = 1e-5;

#[derive(Deserialize)]
struct Fixture {
    bev: BevConfig,
    cases: Vec<Case>,
    crops: Vec<CropCase>,
}

#[derive(Deserialize)]
struct CropCase {
    name: String,
    points_of: String,
    #[serde(rename = "box")]
    bbox: [f64; 7],
    scale: f64,
    expected: Vec<[f64; 3]>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    kind: String,
    points: Vec<[f64; 3]>,
    reference: Option<[f64; 7]>,
    expected: Sparse,
}

#[derive(Deserialize)]
struct Sparse {
    shape: [usize; 3],
    index: Vec<usize>,
    value: Vec<f32>,
}

fn fixture() -> Fixture {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bev_cases.json");
    let text = std::fs::read_to_string(&path).expect("fixture present");
    serde_json::from_str(&text).expect("fixture parses")
}

fn cloud(points: &[[f64; 3]]) -> PointCloud {
    // The stored values are exact float32 values, so the cast is exact.
    PointCloud::new(
        points
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, 0.0])
            .collect(),
    )
}

fn dense(s: &Sparse) -> Vec<f32> {
    let mut out = vec![0.0f32; s.shape.iter().product()];
    for (&i, &v) in s.index.iter().zip(&s.value) {
        out[i] = v;
    }
    out
}

#[test]
fn fixture_uses_the_repository_config() {
    let embedded = Config::load(None).expect("embedded config");
    assert_eq!(Some(fixture().bev), embedded.bev);
}

#[test]
fn rust_rasters_match_python_within_tolerance() {
    let fx = fixture();
    let cfg = &fx.bev;
    assert!(fx.cases.len() >= 5, "fixture has too few cases");
    let mut worst = 0.0f32;
    for case in &fx.cases {
        let points = cloud(&case.points);
        let (got, size) = match case.kind.as_str() {
            "search" => {
                let r = Box3::from_array(case.reference.expect("search case has a reference"));
                (search_bev(&points, &r, cfg), cfg.search_size_px)
            }
            "model" => (model_bev(&points, cfg), cfg.model_size_px),
            other => panic!("unknown case kind {other}"),
        };
        assert_eq!(
            case.expected.shape,
            [cfg.channels(), size, size],
            "{}: shape",
            case.name
        );
        let want = dense(&case.expected);
        assert_eq!(got.len(), want.len(), "{}: length", case.name);
        let mut case_worst = 0.0f32;
        let mut mismatches = 0usize;
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            let d = (g - w).abs();
            if d > TOLERANCE {
                if mismatches < 5 {
                    eprintln!("{}: index {i}: rust {g} python {w}", case.name);
                }
                mismatches += 1;
            }
            case_worst = case_worst.max(d);
        }
        println!(
            "{}: {} non-zeros, max abs diff {case_worst:e}",
            case.name,
            case.expected.index.len()
        );
        assert_eq!(mismatches, 0, "{}: {mismatches} values differ", case.name);
        worst = worst.max(case_worst);
    }
    println!("max abs diff over all cases: {worst:e}");
}

#[test]
fn raster_is_order_independent_and_detects_a_moved_point() {
    let fx = fixture();
    let cfg = &fx.bev;
    let case = fx
        .cases
        .iter()
        .find(|c| c.name == "model_car")
        .expect("model_car case");
    let mut points = cloud(&case.points);
    let base = model_bev(&points, cfg);
    points.points.reverse();
    assert_eq!(model_bev(&points, cfg), base);
    // One point moved by a pixel must change the raster: the comparison above can fail.
    points.points[0][0] += cfg.cell_m() as f32;
    assert_ne!(model_bev(&points, cfg), base);
}

/// The tracker's crop (`tracker::crop_canonical`) computes in float32 relative to the box
/// centre where Python computes in float64 and rounds once, so coordinates agree within the
/// tolerance rather than bit for bit, and membership could differ for a point within ~1e-6 m
/// of a face (none in these cases).
#[test]
fn tracker_crop_matches_python_crop_within_tolerance() {
    let fx = fixture();
    let embedded = Config::load(None).expect("embedded config");
    assert!(!fx.crops.is_empty(), "fixture has no crop cases");
    let mut worst = 0.0f64;
    for crop in &fx.crops {
        assert_eq!(
            crop.scale, embedded.tracker.crop_scale,
            "{}: crop scale",
            crop.name
        );
        let source = fx
            .cases
            .iter()
            .find(|c| c.name == crop.points_of)
            .expect("crop source case");
        let got = crop_canonical(
            &cloud(&source.points),
            &Box3::from_array(crop.bbox),
            crop.scale,
        );
        assert!(
            crop.expected.len() > 100,
            "{}: crop too small to test",
            crop.name
        );
        assert_eq!(got.len(), crop.expected.len(), "{}: point count", crop.name);
        for (g, w) in got.points.iter().zip(&crop.expected) {
            for k in 0..3 {
                worst = worst.max((g[k] as f64 - w[k]).abs());
            }
        }
        println!(
            "{}: {} points, max abs diff {worst:e}",
            crop.name,
            got.len()
        );
    }
    assert!(
        worst <= TOLERANCE as f64,
        "crop coordinates differ by {worst}"
    );
}

/// Timing on a 120k-point frame; run with
/// `cargo test --release --test learned -- search_bev_speed --ignored --nocapture`.
#[test]
#[ignore]
fn search_bev_speed_on_a_120k_frame() {
    use rand::{Rng, SeedableRng};
    let cfg = Config::load(None).expect("config").bev.expect("[bev]");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let points = (0..120_000)
        .map(|_| {
            [
                rng.random_range(-40.0f32..40.0),
                rng.random_range(-40.0f32..40.0),
                rng.random_range(-2.5f32..1.0),
                0.0,
            ]
        })
        .collect();
    let frame = PointCloud::new(points);
    let reference = Box3::new([3.0, -2.0, -0.8], [4.0, 1.8, 1.5], 0.4);
    let mut times = Vec::new();
    for _ in 0..50 {
        let t = std::time::Instant::now();
        let r = search_bev(&frame, &reference, &cfg);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        assert_eq!(r.len(), 3 * cfg.search_size_px * cfg.search_size_px);
    }
    times.sort_by(f64::total_cmp);
    let s = cfg.search_size_px;
    println!(
        "search_bev 120k points -> 3x{s}x{s}: p50 {:.3} ms, max {:.3} ms",
        times[times.len() / 2],
        times[times.len() - 1]
    );
}

/// Each class's merged `[bev]`, `[rpn]`, `[siamese3d]` and `[train]` equal the Python merge's
/// (tests/fixtures/class_configs.json, written by `python -m bevtrack_train.parity`).
#[test]
fn class_overrides_merge_as_in_python() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/class_configs.json");
    let text = std::fs::read_to_string(&path).expect("class fixture present");
    let python: serde_json::Value = serde_json::from_str(&text).expect("class fixture parses");
    let base = Config::load(None).expect("embedded config");
    let mut differs_from_base = 0;
    for class in bevtrack::kitti::ObjectClass::SOT {
        let ours = base.for_class(class).expect("merges");
        let json = |v: Result<serde_json::Value, _>| v.expect("serialises");
        let sections = [
            ("bev", json(serde_json::to_value(&ours.bev))),
            ("rpn", json(serde_json::to_value(&ours.rpn))),
            ("siamese3d", json(serde_json::to_value(&ours.siamese3d))),
            ("train", json(serde_json::to_value(&ours.train))),
        ];
        for (name, value) in sections {
            assert_eq!(value, python[class.as_str()][name], "{class} [{name}]");
        }
        differs_from_base += usize::from(ours.bev != base.bev);
    }
    assert!(
        differs_from_base > 0,
        "no class overrides [bev]: nothing checked"
    );
}
