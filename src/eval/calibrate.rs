//! Fitting a [`Calibration`]: the confidence features of every tracked frame of a run against
//! whether its box was on target, by an L2-regularised logistic regression over standardised
//! features (Newton's method; a few coefficients, so a dense solve is all it needs). The
//! penalty is chosen by leave-one-scene-out cross-validation (the features shift from scene to
//! scene, and a strongly shrunk model ranks held-out scenes better), then the shrunk logit is
//! mapped to probabilities by an isotonic fit on all frames (pool-adjacent-violators), since
//! shrinking flattens the logistic probabilities and the logit's relation to being on target
//! need not be logistic.

use super::lost::{auroc, ece};
use super::record::FrameRecord;
use crate::error::{Error, Result};
use crate::tracker::FEATURE_NAMES;
use crate::tracker::confidence::{FEATURE_COUNT, probability};

/// The L2 penalties tried (per frame, on the standardised weights); the smallest keeps a
/// feature that separates the labels perfectly from running off to infinity.
pub const L2_GRID: [f64; 6] = [1e-3, 1e-2, 0.1, 0.3, 1.0, 3.0];

/// Newton steps at most; the log-likelihood is concave, so it converges in a handful.
const MAX_STEPS: usize = 50;

/// The fitted model: standardisation, weights, bias; and its figures on the frames it saw.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
    pub weights: Vec<f64>,
    pub bias: f64,
    /// (logit, probability) knots; empty: the logistic function.
    pub map: Vec<[f64; 2]>,
    pub frames: usize,
    pub on_target: usize,
    pub auroc: Option<f64>,
    pub ece: Option<f64>,
    /// The penalty chosen and its leave-one-scene-out AUROC (None with a single scene).
    pub l2: f64,
    pub cv_auroc: Option<f64>,
}

/// The tracked frames of a run that carry features: each one's features, whether it was on
/// target, and its scene (the cross-validation's groups).
#[derive(Debug, Clone, Default)]
pub struct Samples {
    pub rows: Vec<[f64; FEATURE_COUNT]>,
    pub labels: Vec<bool>,
    pub scenes: Vec<u32>,
}

/// The [`Samples`] of `records`.
pub fn samples(records: &[FrameRecord], on_target_iou: f64) -> Samples {
    let mut s = Samples::default();
    for r in records {
        let Some(row) = r
            .features
            .as_ref()
            .and_then(|f| <[f64; FEATURE_COUNT]>::try_from(f.as_slice()).ok())
        else {
            continue;
        };
        s.rows.push(row);
        s.labels.push(r.iou3d >= on_target_iou);
        s.scenes.push(r.scene);
    }
    s
}

/// The calibration of `samples`: the penalty of [`L2_GRID`] with the best leave-one-scene-out
/// AUROC (the largest on ties; the largest outright with a single scene), refitted on every
/// frame, its logit mapped by an isotonic fit. Needs frames both on and off target.
pub fn calibrate(samples: &Samples) -> Result<Fit> {
    let mut scenes = samples.scenes.clone();
    scenes.sort_unstable();
    scenes.dedup();
    let mut best: (f64, Option<f64>) = (L2_GRID[L2_GRID.len() - 1], None);
    if scenes.len() > 1 {
        for &l2 in &L2_GRID {
            let cv = cross_validated_auroc(samples, &scenes, l2);
            tracing::info!(l2, cv_auroc = ?cv, "leave-one-scene-out AUROC");
            if cv.is_some_and(|a| best.1.is_none_or(|b| a >= b)) {
                best = (l2, cv);
            }
        }
    }
    let mut fit = fit(&samples.rows, &samples.labels, best.0)?;
    isotonic_map(&mut fit, &samples.rows, &samples.labels);
    fit.cv_auroc = best.1;
    Ok(fit)
}

/// The mean over scenes of the AUROC on a scene of the model fitted on the others (a scene
/// whose frames are all of one kind is skipped).
fn cross_validated_auroc(samples: &Samples, scenes: &[u32], l2: f64) -> Option<f64> {
    let mut total = (0.0, 0usize);
    for &held in scenes {
        let split = |held_out: bool| -> (Vec<[f64; FEATURE_COUNT]>, Vec<bool>) {
            samples
                .rows
                .iter()
                .zip(&samples.labels)
                .zip(&samples.scenes)
                .filter(|(_, s)| (**s == held) == held_out)
                .map(|((r, l), _)| (*r, *l))
                .unzip()
        };
        let (train, train_labels) = split(false);
        let (test, test_labels) = split(true);
        let Ok(model) = fit(&train, &train_labels, l2) else {
            continue;
        };
        let p: Vec<f64> = test.iter().map(|r| model.probability(r)).collect();
        if let Some(a) = auroc(&p, &test_labels) {
            total = (total.0 + a, total.1 + 1);
        }
    }
    (total.1 > 0).then(|| total.0 / total.1 as f64)
}

/// Replaces the logistic function by the isotonic fit of the labels on the logit (pool
/// adjacent violators), as knots at each pooled block's mean logit, and recomputes the figures.
fn isotonic_map(fit: &mut Fit, rows: &[[f64; FEATURE_COUNT]], labels: &[bool]) {
    let mut pairs: Vec<(f64, f64)> = rows
        .iter()
        .zip(labels)
        .map(|(r, &l)| (fit.logit(r), f64::from(u8::from(l))))
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Blocks of (sum of logits, sum of labels, frames), merged while their means decrease.
    let mut blocks: Vec<(f64, f64, f64)> = Vec::new();
    for (z, y) in pairs {
        blocks.push((z, y, 1.0));
        while let [.., a, b] = blocks[..] {
            if a.1 / a.2 < b.1 / b.2 {
                break;
            }
            blocks.pop();
            blocks.pop();
            blocks.push((a.0 + b.0, a.1 + b.1, a.2 + b.2));
        }
    }
    fit.map = blocks.iter().map(|b| [b.0 / b.2, b.1 / b.2]).collect();
    // Equal mean logits (ties across blocks) would make the map ambiguous: keep the last.
    fit.map.dedup_by(|later, earlier| {
        let same = later[0] <= earlier[0];
        if same {
            *earlier = *later;
        }
        same
    });
    let p: Vec<f64> = rows.iter().map(|r| fit.probability(r)).collect();
    fit.auroc = auroc(&p, labels);
    fit.ece = ece(&p, labels);
}

impl Fit {
    /// The model's logit of one row of raw features.
    pub fn logit(&self, row: &[f64; FEATURE_COUNT]) -> f64 {
        self.bias
            + (0..FEATURE_COUNT)
                .map(|k| self.weights[k] * (row[k] - self.mean[k]) / self.scale[k])
                .sum::<f64>()
    }

    pub fn probability(&self, row: &[f64; FEATURE_COUNT]) -> f64 {
        probability(&self.map, self.logit(row))
    }
}

/// Fits the logistic model of `labels` on `rows` under the L2 penalty `l2`. Needs frames of
/// both kinds.
pub fn fit(rows: &[[f64; FEATURE_COUNT]], labels: &[bool], l2: f64) -> Result<Fit> {
    let on_target = labels.iter().filter(|&&l| l).count();
    if rows.len() != labels.len() || on_target == 0 || on_target == labels.len() {
        return Err(Error::InvalidArgument(format!(
            "a calibration needs tracked frames both on and off target; these {} frames have {} \
             on target (use a split with more tracklets, or a lower [lost] on_target_iou)",
            labels.len(),
            on_target
        )));
    }
    if let Some(i) = rows.iter().position(|r| !r.iter().all(|x| x.is_finite())) {
        return Err(Error::InvalidArgument(format!(
            "frame {i}'s features are not finite: {:?}",
            rows[i]
        )));
    }
    let n = rows.len() as f64;
    let mean: Vec<f64> = (0..FEATURE_COUNT)
        .map(|k| rows.iter().map(|r| r[k]).sum::<f64>() / n)
        .collect();
    // A constant feature (a generator without scores) keeps scale 1: its weight then stays 0.
    let scale: Vec<f64> = (0..FEATURE_COUNT)
        .map(|k| {
            let var = rows.iter().map(|r| (r[k] - mean[k]).powi(2)).sum::<f64>() / n;
            if var > 1e-18 { var.sqrt() } else { 1.0 }
        })
        .collect();
    let z: Vec<[f64; FEATURE_COUNT]> = rows
        .iter()
        .map(|r| std::array::from_fn(|k| (r[k] - mean[k]) / scale[k]))
        .collect();
    let theta = newton(&z, labels, l2)?;
    let (weights, bias) = (theta[..FEATURE_COUNT].to_vec(), theta[FEATURE_COUNT]);
    let p: Vec<f64> = z.iter().map(|x| sigmoid(linear(&theta, x))).collect();
    Ok(Fit {
        mean,
        scale,
        weights,
        bias,
        map: Vec::new(),
        frames: rows.len(),
        on_target,
        auroc: auroc(&p, labels),
        ece: ece(&p, labels),
        l2,
        cv_auroc: None,
    })
}

const DIM: usize = FEATURE_COUNT + 1;

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// θ·x + bias (θ's last entry).
fn linear(theta: &[f64; DIM], x: &[f64; FEATURE_COUNT]) -> f64 {
    theta[FEATURE_COUNT] + x.iter().zip(theta).map(|(a, b)| a * b).sum::<f64>()
}

/// Maximises the penalised log-likelihood: θ ← θ − H⁻¹ g until the step is tiny.
fn newton(z: &[[f64; FEATURE_COUNT]], labels: &[bool], l2: f64) -> Result<[f64; DIM]> {
    let n = z.len() as f64;
    let mut theta = [0.0; DIM];
    for _ in 0..MAX_STEPS {
        let mut grad = [0.0; DIM];
        let mut hess = [[0.0; DIM]; DIM];
        for (x, &y) in z.iter().zip(labels) {
            let p = sigmoid(linear(&theta, x));
            let w = (p * (1.0 - p)).max(1e-12);
            let xs: [f64; DIM] =
                std::array::from_fn(|k| if k < FEATURE_COUNT { x[k] } else { 1.0 });
            for a in 0..DIM {
                grad[a] += (p - f64::from(u8::from(y))) * xs[a] / n;
                for b in 0..DIM {
                    hess[a][b] += w * xs[a] * xs[b] / n;
                }
            }
        }
        for k in 0..FEATURE_COUNT {
            grad[k] += l2 * theta[k];
            // A feature that is constant over the frames still needs a pivot.
            hess[k][k] += l2.max(1e-9);
        }
        let step = solve(hess, grad).ok_or_else(|| {
            Error::InvalidArgument("the calibration's fit is singular".to_string())
        })?;
        for k in 0..DIM {
            theta[k] -= step[k];
        }
        if step.iter().map(|s| s.abs()).fold(0.0, f64::max) < 1e-10 {
            break;
        }
    }
    Ok(theta)
}

/// Gaussian elimination with partial pivoting; None for a singular matrix.
fn solve(mut a: [[f64; DIM]; DIM], mut b: [f64; DIM]) -> Option<[f64; DIM]> {
    for col in 0..DIM {
        let pivot = (col..DIM).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-14 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        let pivot_row = a[col];
        for row in col + 1..DIM {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row][col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; DIM];
    for row in (0..DIM).rev() {
        let tail: f64 = (row + 1..DIM).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - tail) / a[row][row];
    }
    Some(x)
}

/// The feature names, for a calibration file.
pub fn feature_names() -> Vec<String> {
    FEATURE_NAMES.iter().map(|s| s.to_string()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_fit_recovers_a_known_logistic_model_and_ranks_well() {
        // Labels drawn from sigmoid(3·x0 − 2·x5 + 0.5) over uniform features; x3 is constant.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut rows = Vec::new();
        let mut labels = Vec::new();
        for _ in 0..20_000 {
            let mut r = [0.0; FEATURE_COUNT];
            for (k, v) in r.iter_mut().enumerate() {
                *v = if k == 3 {
                    0.7
                } else {
                    rng.random_range(-1.0..1.0)
                };
            }
            let p = sigmoid(3.0 * r[0] - 2.0 * r[5] + 0.5);
            labels.push(rng.random_bool(p));
            rows.push(r);
        }
        let fit = fit(&rows, &labels, 1e-3).expect("fits");
        // Back on the raw scale: weight / scale.
        let raw = |k: usize| fit.weights[k] / fit.scale[k];
        assert!((raw(0) - 3.0).abs() < 0.25, "w0 {}", raw(0));
        assert!((raw(5) + 2.0).abs() < 0.25, "w5 {}", raw(5));
        assert!(raw(1).abs() < 0.2, "w1 {}", raw(1));
        assert!(
            fit.weights[3].abs() < 1e-9,
            "a constant feature gets no weight"
        );
        assert!(fit.ece.unwrap() < 0.03, "calibrated: {:?}", fit.ece);
        assert!(fit.auroc.unwrap() > 0.8, "{:?}", fit.auroc);
    }

    #[test]
    fn shrunk_fits_are_mapped_to_calibrated_probabilities() {
        // Two scenes of the same model: the penalty is chosen by holding each out, and the
        // isotonic map brings a shrunk fit back to calibrated probabilities.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut s = Samples::default();
        for i in 0..8_000 {
            let mut r = [0.0; FEATURE_COUNT];
            for v in r.iter_mut() {
                *v = rng.random_range(-1.0..1.0);
            }
            s.labels.push(rng.random_bool(sigmoid(4.0 * r[1] + 1.0)));
            s.rows.push(r);
            s.scenes.push(17 + (i % 2));
        }
        let shrunk = fit(&s.rows, &s.labels, 3.0).expect("fits");
        let calibrated = calibrate(&s).expect("calibrates");
        assert!(L2_GRID.contains(&calibrated.l2));
        assert!(
            calibrated.cv_auroc.is_some_and(|a| a > 0.8),
            "{:?}",
            calibrated.cv_auroc
        );
        assert!(
            shrunk.ece.unwrap() > 0.05,
            "shrinking flattens: {:?}",
            shrunk.ece
        );
        assert!(calibrated.ece.unwrap() < 0.03, "{:?}", calibrated.ece);
        assert!(
            calibrated
                .map
                .windows(2)
                .all(|w| w[0][0] < w[1][0] && w[0][1] <= w[1][1]),
            "increasing knots"
        );
    }

    #[test]
    fn one_kind_of_frame_only_is_refused() {
        let rows = vec![[0.0; FEATURE_COUNT]; 3];
        let e = fit(&rows, &[true, true, true], 1e-3)
            .unwrap_err()
            .to_string();
        assert!(e.contains("both on and off target"), "{e}");
    }
}
