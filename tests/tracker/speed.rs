//! Step cost per search space at C = 147 on a ~120k-point frame. Ignored by default; run with
//! `cargo test --release --test tracker -- speed:: --ignored --nocapture`.
//!
//! The background is a real KITTI HDL-64E scan (`../shared/data/kitti-object-samples`, 127k
//! points) when present, else a synthetic 120k-point frame; a synthetic car drives through it.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use bevtrack::config::Config;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::tracker::synthetic::{SceneSpec, moving_object_sequence, visible_surface_points};
use bevtrack::tracker::{
    Aggregation, CandidateScorer, ChamferScorer, ExhaustiveGrid, KalmanSampler, ParticleFilter,
    ProposalGenerator, SearchKind, SingleObjectTracker, TrackerConfig, TrackerOptions,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn background() -> (PointCloud, &'static str) {
    let scan = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/kitti-object-samples/training/velodyne/000002.bin");
    if let Ok(bytes) = std::fs::read(&scan) {
        let points = bytes
            .chunks_exact(16)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
                [f(0), f(4), f(8), f(12)]
            })
            .collect();
        return (PointCloud::new(points), "KITTI object scan 000002");
    }
    let spec = SceneSpec {
        frames: 1,
        ground_points: 110_000,
        clutter_boxes: 60,
        points_per_clutter_box: 170,
        extent: 40.0,
        ..SceneSpec::default()
    };
    (
        moving_object_sequence(&spec, 1).frames.remove(0),
        "synthetic",
    )
}

/// The Chamfer scorer, timed (nanoseconds added to a shared counter).
struct Timed {
    inner: ChamferScorer,
    nanos: Arc<AtomicU64>,
}

impl CandidateScorer for Timed {
    fn name(&self) -> &str {
        "timed-chamfer"
    }
    fn shape_points(&self) -> Option<usize> {
        self.inner.shape_points()
    }
    fn score(
        &mut self,
        model: &PointCloud,
        candidates: &[PointCloud],
    ) -> bevtrack::Result<Vec<f32>> {
        let t = Instant::now();
        let s = self.inner.score(model, candidates);
        self.nanos
            .fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        s
    }
}

fn generator(search: SearchKind, cfg: &TrackerConfig) -> Box<dyn ProposalGenerator> {
    match search {
        SearchKind::Exhaustive => Box::new(ExhaustiveGrid::new(cfg)),
        SearchKind::Kalman => Box::new(KalmanSampler::new(cfg)),
        SearchKind::Particle => Box::new(ParticleFilter::new(cfg)),
        SearchKind::Rpn => unimplemented!("the learned RPN is timed by `bevtrack bench learned`"),
    }
}

#[test]
#[ignore = "timing; run in release with --ignored --nocapture"]
fn step_cost_per_search_space() {
    let cfg = Config::load(None).unwrap().tracker;
    let (bg, origin) = background();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let frames = 40;
    let boxes: Vec<Box3> = (0..frames)
        .map(|i| Box3::new([8.0 + 0.5 * i as f64, 3.0, -0.98], [4.0, 1.7, 1.5], 0.0))
        .collect();
    let clouds: Vec<PointCloud> = boxes
        .iter()
        .map(|b| {
            let mut c = bg.clone();
            c.points
                .extend(visible_surface_points(b, [0.0; 3], 600, 0.02, &mut rng));
            c
        })
        .collect();
    println!("background: {origin}, {} points per frame", clouds[0].len());
    for search in [
        SearchKind::Exhaustive,
        SearchKind::Kalman,
        SearchKind::Particle,
    ] {
        let options = TrackerOptions {
            search,
            candidates: cfg.grid_candidate_count(),
            aggregation: Aggregation::All,
            scorer: bevtrack::tracker::ScorerKind::Chamfer,
        };
        // The machine may be shared: the best of a few passes is the least disturbed one.
        let steps = (frames - 1) as f64;
        let mut best = (f64::INFINITY, 0.0, 0, 0);
        for _ in 0..3 {
            let nanos = Arc::new(AtomicU64::new(0));
            let mut t = SingleObjectTracker::with_parts(
                &cfg,
                &options,
                generator(search, &cfg),
                Box::new(Timed {
                    inner: ChamferScorer::new(&cfg),
                    nanos: nanos.clone(),
                }),
            );
            t.start(&boxes[0], &clouds[0], 1);
            let started = Instant::now();
            let mut candidates = 0;
            for c in &clouds[1..] {
                candidates += t.step(c, None).unwrap().candidates.len();
            }
            let total_ms = started.elapsed().as_secs_f64() * 1e3 / steps;
            let scorer_ms = nanos.load(Ordering::Relaxed) as f64 * 1e-6 / steps;
            if total_ms < best.0 {
                best = (
                    total_ms,
                    scorer_ms,
                    candidates / (frames - 1),
                    t.model().len(),
                );
            }
        }
        println!(
            "{search:?}: {:.2} ms/frame, of which Chamfer scoring {:.2} ms ({} candidates/frame, \
             model {} points)",
            best.0, best.1, best.2, best.3
        );
    }
}
