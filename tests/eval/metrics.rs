//! Golden tests of the protocol metrics (docs/protocol.md#closed-forms-and-golden-tests).

use bevtrack::eval::metrics::{self, precision, success};
use bevtrack::geometry::{Box3, iou3d, iou3d_exact};

#[test]
fn all_overlaps_one_give_100() {
    assert_eq!(success(&[1.0; 17]), Some(100.0));
}

#[test]
fn all_overlaps_zero_give_2_5() {
    // Only the t = 0 point is 1: 0.5 × 0.05 × 1 × 100.
    let s = success(&[0.0; 9]).unwrap();
    assert!((s - 2.5).abs() < 1e-12, "{s}");
}

#[test]
fn zero_distance_gives_100_and_far_distances_give_0() {
    assert_eq!(precision(&[0.0; 5]), Some(100.0));
    assert_eq!(precision(&[2.0 + 1e-9, 3.0, 50.0]), Some(0.0));
}

#[test]
fn single_distance_is_one_minus_half_d_up_to_the_trapezoid_error() {
    // The curve is a step at d; the trapezoid rule misplaces it by at most half a threshold
    // interval (0.05 m), i.e. 2.5 percentage points on the 2 m axis.
    for d in [0.0, 0.05, 0.37, 0.75, 1.0, 1.23, 1.5, 1.96] {
        let p = precision(&[d]).unwrap();
        let closed_form = 100.0 * (1.0 - d / 2.0);
        assert!(
            (p - closed_form).abs() <= 2.5 + 1e-9,
            "d {d}: {p} vs {closed_form}"
        );
    }
    // Halfway between two thresholds the step's two trapezoid halves cancel exactly.
    assert!((precision(&[0.75]).unwrap() - 62.5).abs() < 1e-9);
}

#[test]
fn success_uses_ge_and_precision_uses_le_at_the_numpy_thresholds() {
    // linspace(0, 1, 21)[3] is 0.15000000000000002: an IoU of 0.15 misses it.
    let t = metrics::thresholds(1.0);
    let at = |v: f64| metrics::success_curve(&[v]).unwrap().values;
    assert_eq!(at(t[3])[3], 1.0);
    assert_eq!(at(0.15)[3], 0.0);
    assert_eq!(at(0.1)[2], 1.0, "IoU equal to the threshold passes (>=)");
    let p = metrics::precision_curve(&[0.1]).unwrap().values;
    assert_eq!(p[1], 1.0, "distance equal to the threshold passes (<=)");
    assert_eq!(p[0], 0.0);
}

#[test]
fn matches_numpy_to_the_last_bit() {
    // Expected values printed by numpy 2.4 running the SC3D/P2B metric code
    // (np.linspace thresholds, `>=` / `<=` fractions, np.trapezoid(...) * 100 / max).
    let overlaps = [
        1.0,
        0.0,
        0.15,
        0.15000000000000002,
        0.3,
        0.55,
        0.8,
        0.999,
        0.42,
        0.6,
        0.05,
        0.7,
    ];
    let distances = [
        0.0,
        0.1,
        0.30000000000000004,
        0.3,
        1.25,
        2.0,
        2.5,
        0.77,
        0.05,
        1.9,
        0.6,
        0.2,
    ];
    assert_eq!(success(&overlaps), Some(47.708333333333336));
    assert_eq!(precision(&distances), Some(62.083333333333336));

    let overlaps2 = [
        0.324, 0.151, 0.651, 0.072, 0.536, 0.366, 0.058, 0.507, 0.037, 0.434, 0.07, 0.091, 0.425,
        0.827, 0.124, 0.223, 0.627, 0.948, 0.577, 0.397, 0.976, 0.047, 0.858, 0.29, 0.144, 0.118,
        0.308, 0.816, 0.181, 0.582, 0.639, 0.372, 0.548, 0.063, 0.06, 0.206, 0.68,
    ];
    let distances2 = [
        1.069, 0.785, 1.464, 1.133, 0.749, 1.986, 1.747, 0.61, 1.436, 1.313, 2.188, 1.824, 0.72,
        2.45, 0.295, 1.045, 1.893, 0.38, 1.222, 0.098, 1.671, 1.911, 1.433, 2.189, 0.784, 1.738,
        1.486, 1.45, 1.141, 2.1, 2.362, 1.185, 1.66, 0.152, 1.754, 1.618, 2.483,
    ];
    assert_eq!(success(&overlaps2), Some(38.71621621621622));
    assert_eq!(precision(&distances2), Some(32.9054054054054));
}

#[test]
fn scores_approach_the_continuous_means() {
    // With continuous thresholds Success = mean IoU; 21 points approximate it within a bounded
    // trapezoid error (at most half a threshold interval per frame: 2.5 points).
    let overlaps: Vec<f64> = (0..200).map(|i| (i as f64 * 0.618_034) % 1.0).collect();
    let mean = overlaps.iter().sum::<f64>() / overlaps.len() as f64 * 100.0;
    assert!((success(&overlaps).unwrap() - mean).abs() < 2.5);
}

#[test]
fn no_frames_give_no_score() {
    assert_eq!(success(&[]), None);
    assert_eq!(precision(&[]), None);
}

#[test]
fn vertical_overlap_is_the_protocol_c_minus_h_span() {
    // Same footprint, heights 2 and 1, centres 0 and 0.75: protocol spans [-2, 0] and
    // [-0.25, 0.75] overlap by 0.25; the true spans [-1, 1] and [0.25, 1.25] by 0.75.
    let a = Box3::new([0.0, 0.0, 0.0], [2.0, 2.0, 2.0], 0.0);
    let b = Box3::new([0.0, 0.0, 0.75], [2.0, 2.0, 1.0], 0.0);
    let protocol = 4.0 * 0.25 / (8.0 + 4.0 - 1.0);
    assert!((iou3d(&a, &b) - protocol).abs() < 1e-12);
    assert!((iou3d_exact(&a, &b) - protocol).abs() > 0.1);
    // The evaluator's records use the protocol IoU.
    let best = bevtrack::eval::BestProposal::single(&b, &a);
    assert!((best.iou3d - protocol).abs() < 1e-12);
}
