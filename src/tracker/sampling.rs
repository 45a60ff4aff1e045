//! Shared pieces of the score-driven samplers: offsets ⇄ boxes, scores → weights, Gaussian draws.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::geometry::Box3;

/// A search offset in the reference box's frame: (dx m, dy m, dyaw **degrees**), SC3D's layout.
pub type Offset = [f64; 3];

/// The candidate box at `offset` from `reference` (z and size kept, as SC3D's getOffsetBB).
pub fn apply_offset(reference: &Box3, offset: &Offset) -> Box3 {
    reference.offset(offset[0], offset[1], 0.0, offset[2].to_radians())
}

/// The offset of `candidate` from `reference` (the inverse of [`apply_offset`], z ignored).
pub fn offset_of(reference: &Box3, candidate: &Box3) -> Offset {
    let [dx, dy, _, dyaw] = reference.offset_to(candidate);
    [dx, dy, dyaw.to_degrees()]
}

/// Scores of one frame → sampling weights: min-max normalised to [0, 1] within the frame, raised
/// to `power`, floored at `floor`.
///
/// Min-max because scorers live on different scales (−Chamfer metres, cosine similarity), and
/// SC3D's sampler, fed raw cosine scores in about [0, 1] clipped at 1e-5, expects weights of that
/// shape; `power` > 1 sharpens them. A frame whose scores are all equal gives equal weights 1.
/// The caller has rejected non-finite scores.
pub fn score_weights(scores: &[f32], power: f64, floor: f64) -> Vec<f64> {
    let (lo, hi) = scores
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &s| {
            (lo.min(s as f64), hi.max(s as f64))
        });
    let range = hi - lo;
    scores
        .iter()
        .map(|&s| {
            if range > 0.0 {
                ((s as f64 - lo) / range).powf(power).max(floor)
            } else {
                1.0
            }
        })
        .collect()
}

/// Lower Cholesky factor of a symmetric 3×3 covariance. Samples that all coincide give a singular
/// matrix; a jitter grown from 1e-9 keeps the factor defined (the draws then stay where the data
/// are), and a diagonal fallback covers anything still not positive definite.
pub fn cholesky3(cov: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut jitter = 0.0;
    for _ in 0..8 {
        if let Some(l) = try_cholesky3(cov, jitter) {
            return l;
        }
        jitter = if jitter == 0.0 { 1e-9 } else { jitter * 100.0 };
    }
    let mut l = [[0.0; 3]; 3];
    for (k, row) in l.iter_mut().enumerate() {
        row[k] = cov[k][k].max(0.0).sqrt();
    }
    l
}

#[allow(clippy::needless_range_loop)] // matrix indices read clearer than iterator chains
fn try_cholesky3(a: &[[f64; 3]; 3], jitter: f64) -> Option<[[f64; 3]; 3]> {
    let mut l = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..=i {
            let mut sum = a[i][j] + if i == j { jitter } else { 0.0 };
            for k in 0..j {
                sum -= l[i][k] * l[j][k];
            }
            if i == j {
                if !(sum > 0.0 && sum.is_finite()) {
                    return None;
                }
                l[i][j] = sum.sqrt();
            } else {
                l[i][j] = sum / l[j][j];
            }
        }
    }
    Some(l)
}

/// One draw from N(mean, L Lᵀ).
pub fn sample_gaussian3(mean: &Offset, chol: &[[f64; 3]; 3], rng: &mut ChaCha8Rng) -> Offset {
    let z: [f64; 3] = [
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    ];
    let mut out = *mean;
    for i in 0..3 {
        for k in 0..=i {
            out[i] += chol[i][k] * z[k];
        }
    }
    out
}

/// A diagonal covariance from per-axis variances.
pub fn diagonal(var: &[f64; 3]) -> [[f64; 3]; 3] {
    [[var[0], 0.0, 0.0], [0.0, var[1], 0.0], [0.0, 0.0, var[2]]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn weights_are_min_max_with_floor() {
        let w = score_weights(&[-3.0, -1.0, -2.0], 1.0, 1e-5);
        assert_eq!(w, vec![1e-5, 1.0, 0.5]);
        let sharp = score_weights(&[-3.0, -1.0, -2.0], 2.0, 1e-5);
        assert!((sharp[2] - 0.25).abs() < 1e-12);
        assert_eq!(score_weights(&[2.0, 2.0], 1.0, 1e-5), vec![1.0, 1.0]);
    }

    #[test]
    fn offsets_round_trip() {
        let r = Box3::new([5.0, 2.0, -1.0], [4.0, 1.7, 1.5], 2.5);
        let o = [1.2, -0.7, 8.0];
        let back = offset_of(&r, &apply_offset(&r, &o));
        for k in 0..3 {
            assert!((back[k] - o[k]).abs() < 1e-9, "{back:?}");
        }
    }

    #[test]
    fn gaussian_draws_match_covariance() {
        let cov = [[1.0, 0.5, 0.0], [0.5, 2.0, 0.3], [0.0, 0.3, 10.0]];
        let l = cholesky3(&cov);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 20000;
        let draws: Vec<Offset> = (0..n)
            .map(|_| sample_gaussian3(&[1.0, -1.0, 0.0], &l, &mut rng))
            .collect();
        let mean: Vec<f64> = (0..3)
            .map(|k| draws.iter().map(|d| d[k]).sum::<f64>() / n as f64)
            .collect();
        assert!((mean[0] - 1.0).abs() < 0.05 && (mean[1] + 1.0).abs() < 0.05);
        let c01 = draws
            .iter()
            .map(|d| (d[0] - mean[0]) * (d[1] - mean[1]))
            .sum::<f64>()
            / n as f64;
        assert!((c01 - 0.5).abs() < 0.06, "{c01}");
        let singular = cholesky3(&[[0.0; 3]; 3]);
        assert!(singular.iter().flatten().all(|v| v.is_finite()));
    }
}
