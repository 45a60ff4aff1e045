//! Success and Precision exactly as the published SOT evaluators compute them
//! (docs/protocol.md#success-and-precision): 21 thresholds from `numpy.linspace`, the fraction
//! of frames with IoU ≥ t (Success) or centre distance ≤ t (Precision), integrated with
//! `numpy.trapezoid` and scaled to a percentage. Every floating-point step follows numpy's order
//! of operations, so the scores match SC3D/P2B/Open3DSOT to the last bit on the same per-frame
//! values.

use serde::{Deserialize, Serialize};

/// Number of thresholds of both curves.
pub const THRESHOLD_COUNT: usize = 21;
/// Largest Success threshold (IoU).
pub const SUCCESS_MAX_OVERLAP: f64 = 1.0;
/// Largest Precision threshold (metres).
pub const PRECISION_MAX_DISTANCE: f64 = 2.0;

/// `numpy.linspace(0, max, 21)`: `i * (max / 20)`, with the last value set to `max` exactly.
/// (So e.g. the fourth Success threshold is 0.15000000000000002, and an IoU of exactly 0.15
/// does not reach it — as in the reference code.)
pub fn thresholds(max: f64) -> [f64; THRESHOLD_COUNT] {
    let step = max / (THRESHOLD_COUNT - 1) as f64;
    let mut t = [0.0; THRESHOLD_COUNT];
    for (i, v) in t.iter_mut().enumerate() {
        *v = i as f64 * step;
    }
    t[THRESHOLD_COUNT - 1] = max;
    t
}

/// A sampled curve: `values[i]` is the fraction of frames passing `thresholds[i]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub thresholds: Vec<f64>,
    pub values: Vec<f64>,
}

impl Curve {
    /// Trapezoid area ×100 / the axis maximum: the reported percentage.
    pub fn auc(&self) -> f64 {
        let max = self.thresholds.last().copied().unwrap_or(1.0);
        trapezoid(&self.values, &self.thresholds) * 100.0 / max
    }
}

/// Success curve of pooled per-frame overlaps; `None` when there are no frames.
pub fn success_curve(overlaps: &[f64]) -> Option<Curve> {
    curve(overlaps, SUCCESS_MAX_OVERLAP, |v, t| v >= t)
}

/// Precision curve of pooled per-frame centre distances; `None` when there are no frames.
pub fn precision_curve(distances: &[f64]) -> Option<Curve> {
    curve(distances, PRECISION_MAX_DISTANCE, |v, t| v <= t)
}

/// Success AUC in percent (100 = every frame IoU 1; 2.5 = every frame IoU 0).
pub fn success(overlaps: &[f64]) -> Option<f64> {
    success_curve(overlaps).map(|c| c.auc())
}

/// Precision AUC in percent (distances ≥ 2 m contribute nothing).
pub fn precision(distances: &[f64]) -> Option<f64> {
    precision_curve(distances).map(|c| c.auc())
}

fn curve(values: &[f64], max: f64, passes: impl Fn(f64, f64) -> bool) -> Option<Curve> {
    if values.is_empty() {
        return None;
    }
    let t = thresholds(max);
    let n = values.len() as f64;
    let fractions = t
        .iter()
        .map(|&th| values.iter().filter(|&&v| passes(v, th)).count() as f64 / n)
        .collect();
    Some(Curve {
        thresholds: t.to_vec(),
        values: fractions,
    })
}

/// `numpy.trapezoid(y, x)`: the element terms `(dx * (y[i+1] + y[i])) / 2`, summed in numpy's
/// pairwise order.
pub fn trapezoid(y: &[f64], x: &[f64]) -> f64 {
    let terms: Vec<f64> = x
        .windows(2)
        .zip(y.windows(2))
        .map(|(xs, ys)| (xs[1] - xs[0]) * (ys[1] + ys[0]) / 2.0)
        .collect();
    // `add.reduce` starts from the identity 0 and adds the pairwise sum of all elements.
    0.0 + numpy_pairwise_sum(&terms)
}

/// numpy's pairwise summation (`pairwise_sum_DOUBLE`): sequential below 8 elements, eight
/// interleaved accumulators up to a block of 128, recursive halves above.
fn numpy_pairwise_sum(a: &[f64]) -> f64 {
    const BLOCK: usize = 128;
    let n = a.len();
    if n < 8 {
        let mut s = 0.0;
        for v in a {
            s += v;
        }
        s
    } else if n <= BLOCK {
        let mut r = [0.0; 8];
        r.copy_from_slice(&a[..8]);
        let full = n - n % 8;
        let mut i = 8;
        while i < full {
            for (j, acc) in r.iter_mut().enumerate() {
                *acc += a[i + j];
            }
            i += 8;
        }
        let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for v in &a[full..] {
            s += v;
        }
        s
    } else {
        let mut half = n / 2;
        half -= half % 8;
        numpy_pairwise_sum(&a[..half]) + numpy_pairwise_sum(&a[half..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_are_numpy_linspace() {
        let s = thresholds(1.0);
        assert_eq!(s[0], 0.0);
        assert_eq!(s[3], 0.15000000000000002);
        assert_eq!(s[20], 1.0);
        let p = thresholds(2.0);
        assert_eq!(p[3], 0.30000000000000004);
        assert_eq!(p[20], 2.0);
    }

    #[test]
    fn pairwise_sum_differs_from_naive_where_numpy_does() {
        // Large-then-small values: the naive left fold loses the small ones, the blocked sum
        // adds them within their accumulator first.
        let mut a = vec![1e16, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
        a.extend([1.0; 8]);
        let naive: f64 = a.iter().fold(0.0, |s, v| s + v);
        assert_eq!(naive, 1e16);
        assert_eq!(numpy_pairwise_sum(&a), 1e16 + 16.0 - 2.0);
    }
}
