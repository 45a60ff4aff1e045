//! The tracker's parts on their own: search spaces, model aggregation, shapes, Chamfer scoring.

use bevtrack::config::Config;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::tracker::synthetic::visible_surface_points;
use bevtrack::tracker::{
    Aggregation, CandidateScorer, ChamferScorer, ExhaustiveGrid, KalmanSampler, ModelAggregator,
    Offset, ParticleFilter, ProposalContext, ProposalGenerator, TrackerConfig, apply_offset,
    candidate_shape, crop_canonical, offset_of, resample_points, score_weights,
    systematic_resample,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn config() -> TrackerConfig {
    Config::load(None).expect("embedded config").tracker
}

fn reference() -> Box3 {
    Box3::new([12.0, -4.0, -0.9], [4.2, 1.8, 1.5], 0.8)
}

fn propose(g: &mut dyn ProposalGenerator, reference: &Box3, count: usize) -> Vec<Box3> {
    let (frame, model) = (PointCloud::default(), PointCloud::default());
    g.propose(&ProposalContext {
        reference,
        frame: &frame,
        model: &model,
        count,
    })
    .unwrap()
    .into_parts()
    .0
}

#[test]
fn exhaustive_grid_is_sc3d_7x7x3() {
    let cfg = config();
    assert_eq!(cfg.grid_candidate_count(), 147);
    let r = reference();
    let mut g = ExhaustiveGrid::new(&cfg);
    g.reset(&r);
    let boxes = propose(&mut g, &r, 147);
    assert_eq!(boxes.len(), 147);
    let mut keys: Vec<(i64, i64, i64)> = boxes
        .iter()
        .map(|b| {
            assert_eq!((b.l, b.w, b.h, b.z), (r.l, r.w, r.h, r.z));
            let o = offset_of(&r, b);
            let k = (
                o[0].round() as i64,
                o[1].round() as i64,
                o[2].round() as i64,
            );
            // On the lattice: whole metres, whole tens of degrees.
            assert!((o[0] - k.0 as f64).abs() < 1e-9 && (o[1] - k.1 as f64).abs() < 1e-9);
            assert!((o[2] - k.2 as f64).abs() < 1e-9);
            assert!(k.0.abs() <= 3 && k.1.abs() <= 3 && [-10, 0, 10].contains(&k.2));
            k
        })
        .collect();
    // The reference comes first, so score ties keep the box in place.
    assert_eq!(keys[0], (0, 0, 0));
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(keys.len(), 147, "candidates are distinct");
    assert!(keys.contains(&(-3, -3, -10)) && keys.contains(&(3, 3, 10)));
}

#[test]
fn exhaustive_grid_other_counts_keep_the_extent() {
    let cfg = config();
    let r = reference();
    let mut g = ExhaustiveGrid::new(&cfg);
    for (count, expected) in [(1, 1), (16, 16), (64, 72), (300, 324)] {
        let boxes = propose(&mut g, &r, count);
        assert_eq!(boxes.len(), expected, "C = {count}");
        if count > 1 {
            let max_dx = boxes
                .iter()
                .map(|b| offset_of(&r, b)[0].abs())
                .fold(0.0, f64::max);
            assert!((max_dx - 3.0).abs() < 1e-9, "C = {count}: extent {max_dx}");
        }
    }
}

/// Scores offsets by closeness to `target` (dx, dy in m, dyaw in degrees scaled down 10×).
fn closeness(offsets: &[Offset], target: Offset) -> Vec<f32> {
    offsets
        .iter()
        .map(|o| {
            let d = (o[0] - target[0]).powi(2)
                + (o[1] - target[1]).powi(2)
                + ((o[2] - target[2]) / 10.0).powi(2);
            -(d.sqrt() as f32)
        })
        .collect()
}

#[test]
fn kalman_sampler_refits_on_all_scored_offsets() {
    let cfg = config();
    let r = reference();
    let mut k = KalmanSampler::new(&cfg);
    k.reseed(3);
    k.reset(&r);
    assert_eq!(k.mean(), [0.0; 3]);
    assert_eq!(k.covariance()[2][2], 10.0, "starts from diag(1, 1, 10)");
    let target = [1.2, -0.8, 4.0];
    let mut all_offsets = Vec::new();
    let mut all_weights = Vec::new();
    let mut previous_gap = f64::INFINITY;
    for frame in 0..4 {
        let boxes = propose(&mut k, &r, 147);
        let offsets: Vec<Offset> = boxes.iter().map(|b| offset_of(&r, b)).collect();
        let scores = closeness(&offsets, target);
        k.observe(&r, &boxes, &scores);
        all_weights.extend(score_weights(
            &scores,
            cfg.kalman_weight_power,
            cfg.score_weight_floor,
        ));
        all_offsets.extend(offsets);
        assert_eq!(k.sample_count(), 147 * (frame + 1), "every sample is kept");
        let m = k.mean();
        let gap = ((m[0] - target[0]).powi(2) + (m[1] - target[1]).powi(2)).sqrt();
        assert!(
            gap < previous_gap,
            "frame {frame}: mean {m:?} not closer to the target"
        );
        previous_gap = gap;
    }
    // The fit is the weighted mean of every offset of the tracklet, not of the last frame.
    let total: f64 = all_weights.iter().sum();
    let m = k.mean();
    for axis in 0..3 {
        let expected = all_offsets
            .iter()
            .zip(&all_weights)
            .map(|(o, w)| o[axis] * w)
            .sum::<f64>()
            / total;
        assert!((m[axis] - expected).abs() < 1e-9, "axis {axis}");
    }
    // Sampling follows the fit.
    let boxes = propose(&mut k, &r, 2000);
    let mean_dx = boxes.iter().map(|b| offset_of(&r, b)[0]).sum::<f64>() / 2000.0;
    assert!((mean_dx - m[0]).abs() < 0.1, "{mean_dx} vs {}", m[0]);
    k.reset(&r);
    assert_eq!((k.sample_count(), k.mean()), (0, [0.0; 3]));
}

#[test]
fn systematic_resampling_follows_the_weights() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let weights = [0.01, 0.01, 0.9, 0.08];
    let idx = systematic_resample(&weights, 100, &mut rng);
    assert_eq!(idx.len(), 100);
    let count = |i| idx.iter().filter(|&&j| j == i).count();
    // Systematic resampling: each index appears floor or ceil of count × weight times.
    assert!((89..=91).contains(&count(2)), "{}", count(2));
    assert!((7..=9).contains(&count(3)), "{}", count(3));
    assert!(count(0) <= 1 && count(1) <= 1);
    assert!(systematic_resample(&[0.0, 0.0], 10, &mut rng).is_empty());
}

#[test]
fn particle_filter_concentrates_on_high_scores() {
    let cfg = config();
    let r = reference();
    let mut pf = ParticleFilter::new(&cfg);
    pf.reseed(11);
    pf.reset(&r);
    let first = propose(&mut pf, &r, 500);
    let spread = |boxes: &[Box3], target: Offset| {
        boxes
            .iter()
            .map(|b| {
                let o = offset_of(&r, b);
                ((o[0] - target[0]).powi(2) + (o[1] - target[1]).powi(2)).sqrt()
            })
            .sum::<f64>()
            / boxes.len() as f64
    };
    let target = [1.5, 1.0, 0.0];
    let offsets: Vec<Offset> = first.iter().map(|b| offset_of(&r, b)).collect();
    pf.observe(&r, &first, &closeness(&offsets, target));
    let (particles, weights) = pf.particles();
    assert_eq!((particles.len(), weights.len()), (500, 500));
    let next = propose(&mut pf, &r, 500);
    let (before, after) = (spread(&first, target), spread(&next, target));
    assert!(
        after < 0.8 * before,
        "mean distance to the high-score region: {before:.2} -> {after:.2}"
    );
    // propose alone does not change the particle set (a failed frame leaves it as it was).
    let kept = pf.particles().0.to_vec();
    propose(&mut pf, &r, 10);
    assert_eq!(pf.particles().0, &kept[..]);
}

/// A crop of `n` points whose reflectance tags the crop.
fn tagged(tag: f32, n: usize) -> PointCloud {
    PointCloud::new((0..n).map(|i| [i as f32, 0.0, 0.0, tag]).collect())
}

fn tags(c: &PointCloud) -> Vec<f32> {
    c.points.iter().map(|p| p[3]).collect()
}

#[test]
fn aggregation_policies_keep_what_they_should() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let run = |policy| {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut m = ModelAggregator::new(policy, 1000);
        m.start(tagged(1.0, 3), &mut rng);
        let after_start = m.model().clone();
        m.update(tagged(2.0, 4), &mut rng);
        m.update(tagged(3.0, 5), &mut rng);
        (after_start, m.model().clone())
    };
    let (s, m) = run(Aggregation::First);
    assert_eq!((s.clone(), m), (tagged(1.0, 3), tagged(1.0, 3)));
    let (s2, m) = run(Aggregation::Previous);
    assert_eq!((s2, m), (s.clone(), tagged(3.0, 5)));
    let (s3, m) = run(Aggregation::FirstAndPrevious);
    assert_eq!(
        tags(&s3),
        vec![1.0; 6],
        "first crop twice right after start"
    );
    assert_eq!(tags(&m), [vec![1.0; 3], vec![3.0; 5]].concat());
    let (s4, m) = run(Aggregation::All);
    assert_eq!(s4, s);
    assert_eq!(
        tags(&m),
        [vec![1.0; 3], vec![2.0; 4], vec![3.0; 5]].concat()
    );
    // An empty crop under `previous` empties the model (SC3D's getModel does the same).
    let mut p = ModelAggregator::new(Aggregation::Previous, 1000);
    p.start(tagged(1.0, 3), &mut rng);
    p.update(PointCloud::default(), &mut rng);
    assert!(p.model().is_empty());
}

#[test]
fn aggregation_all_is_capped_and_samples_every_frame() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut m = ModelAggregator::new(Aggregation::All, 500);
    m.start(tagged(0.0, 100), &mut rng);
    for frame in 1..40 {
        m.update(tagged(frame as f32, 100), &mut rng);
        assert!(m.model().len() <= 500);
    }
    assert_eq!(m.model().len(), 500);
    // A uniform reservoir over 4000 points keeps ~12.5 of each frame's 100; early and late frames
    // are both still there.
    let t = tags(m.model());
    let first_quarter = t.iter().filter(|&&x| x < 10.0).count();
    let last_quarter = t.iter().filter(|&&x| x >= 30.0).count();
    assert!((80..=170).contains(&first_quarter), "{first_quarter}");
    assert!((80..=170).contains(&last_quarter), "{last_quarter}");
}

#[test]
fn resampling_gives_n_points_deterministically() {
    let cfg = config();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let b = reference();
    let frame = PointCloud::new(visible_surface_points(&b, [0.0; 3], 700, 0.01, &mut rng));
    let shape = |seed| candidate_shape(&frame, &b, &cfg, &mut ChaCha8Rng::seed_from_u64(seed));
    let a = shape(1);
    assert_eq!(a.len(), cfg.shape_points);
    assert_eq!(a, shape(1));
    assert_ne!(a, shape(2));
    // Every point is a canonical-frame point of the crop.
    let crop = crop_canonical(&frame, &b, cfg.crop_scale);
    assert!(a.points.iter().all(|p| crop.points.contains(p)));
    for n in [1, 50, 699, 700, 701, 5000] {
        let r = resample_points(&crop, n, &mut rng);
        assert_eq!(r.len(), n);
    }
    // Empty in, empty out (the scorer decides what an empty shape is worth).
    let far = Box3::new([100.0, 100.0, 0.0], [4.0, 1.8, 1.5], 0.0);
    assert!(candidate_shape(&frame, &far, &cfg, &mut rng).is_empty());
}

/// A car's L-shaped point set, seen from the sensor at the origin.
fn l_shaped_car(b: &Box3, rng: &mut ChaCha8Rng) -> Vec<[f32; 4]> {
    visible_surface_points(b, [0.0; 3], 500, 0.02, rng)
}

#[test]
fn chamfer_ranks_the_true_offset_best_in_clutter() {
    for seed in [13, 14, 15, 16] {
        chamfer_ranks_the_true_offset_best(seed);
    }
}

fn chamfer_ranks_the_true_offset_best(seed: u64) {
    let cfg = config();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Search from a reference such that the truth is 1 m ahead, 1 m to the right and 10° off.
    let reference = Box3::new([8.0, 6.0, -0.98], [4.0, 1.7, 1.5], 0.4);
    let truth = apply_offset(&reference, &[1.0, -1.0, 10.0]);
    // The model: the car's crop in its own frame, from a separate scan of it.
    let model_scan = PointCloud::new(l_shaped_car(&truth, &mut rng));
    let model = crop_canonical(&model_scan, &truth, cfg.crop_scale);
    // The frame: a fresh scan of the car, ground, and clutter boxes nearby.
    let mut points = l_shaped_car(&truth, &mut rng);
    for _ in 0..6000 {
        let (x, y) = (rng.random_range(0.0..20.0), rng.random_range(-5.0..15.0));
        points.push([x, y, -1.78, 0.1]);
    }
    for (cx, cy) in [(9.0, 9.5), (13.5, 3.0), (4.5, 6.0)] {
        let clutter = Box3::new([cx, cy, -0.98], [1.0, 1.0, 1.5], 0.2);
        points.extend(visible_surface_points(
            &clutter, [0.0; 3], 300, 0.02, &mut rng,
        ));
    }
    let frame = PointCloud::new(points);
    let grid = ExhaustiveGrid::new(&cfg);
    let offsets = grid.offsets(147);
    let candidates: Vec<Box3> = offsets
        .iter()
        .map(|o| apply_offset(&reference, o))
        .collect();
    let n = cfg.chamfer_points;
    let shapes: Vec<PointCloud> = candidates
        .iter()
        .map(|c| {
            let crop = crop_canonical(&frame, c, cfg.crop_scale);
            resample_points(&crop, n, &mut rng)
        })
        .collect();
    let mut scorer = ChamferScorer::new(&cfg);
    let scores = scorer
        .score(&resample_points(&model, n, &mut rng), &shapes)
        .unwrap();
    let best = (0..scores.len())
        .max_by(|&a, &b| scores[a].total_cmp(&scores[b]))
        .unwrap();
    let truth_index = candidates
        .iter()
        .position(|c| c.center_distance(&truth) < 1e-6 && (c.yaw - truth.yaw).abs() < 1e-6)
        .expect("the truth is on the grid");
    assert_eq!(
        best, truth_index,
        "seed {seed}: best {:?} ({}) vs truth {:?} ({})",
        offsets[best], scores[best], offsets[truth_index], scores[truth_index]
    );
}

#[test]
fn chamfer_gives_empty_shapes_a_finite_low_score() {
    let cfg = config();
    let mut scorer = ChamferScorer::new(&cfg);
    let shape = tagged(0.0, 10);
    let s = scorer
        .score(&shape, &[shape.clone(), PointCloud::default()])
        .unwrap();
    assert_eq!(s[0], 0.0);
    assert_eq!(s[1], -(cfg.chamfer_empty_distance_m as f32));
    let s = scorer.score(&PointCloud::default(), &[shape]).unwrap();
    assert!(s[0].is_finite() && s[0] == -(cfg.chamfer_empty_distance_m as f32));
}

#[test]
fn tracker_config_is_strict_and_validated() {
    let cfg = config();
    cfg.validate().unwrap();
    let text = bevtrack::config::DEFAULT_CONFIG_TOML
        .replace("crop_scale = 1.25", "crop_scale = 1.25\nbogus_key = 3");
    let err = Config::from_toml(&text, "t.toml").unwrap_err().to_string();
    assert!(err.contains("bogus_key"), "{err}");
    let bad = TrackerConfig {
        chamfer_points: 0,
        ..cfg
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("chamfer_points")
    );
}
