//! The learned tracker's targets on the Car test split, checked from the experiment's results so
//! the report says plainly which are met: RPN top-16's best-proposal bound against KF-147's, RPN
//! top-16 + 3D Siamese against KF-147 + 3D Siamese, and the per-frame latency at top-16.

use std::fmt::Write as _;

use super::summary::ClassSummary;

/// RPN top-16 best-proposal Success must reach this multiple of KF-147's.
pub const PROPOSAL_RATIO: f64 = 1.25;
/// p50 whole-step latency at top-16 of one tracker, in ms: the target is stated for a plain
/// 2-core CPU, the smallest machine the tracker is meant to run in real time on.
pub const LATENCY_P50_MS: f64 = 30.0;

/// One target: what it asks, what was measured, and whether it is met (None: not measured).
#[derive(Debug, Clone, PartialEq)]
pub struct TargetCheck {
    pub target: String,
    pub measured: String,
    pub met: Option<bool>,
}

/// What the checks read: the Car runs of RPN top-16 and KF-147 (both with the learned scorer),
/// and the p50 whole step of one tracker at 2 intra-op threads.
pub struct TargetInputs<'a> {
    pub rpn16: Option<&'a ClassSummary>,
    pub kf147: Option<&'a ClassSummary>,
    pub step_p50_ms: Option<f64>,
}

fn best_success(s: Option<&ClassSummary>) -> Option<f64> {
    s?.best_proposal.as_ref()?.success
}

fn versus(target: &str, ours: Option<f64>, theirs: Option<f64>) -> TargetCheck {
    match (ours, theirs) {
        (Some(a), Some(b)) => TargetCheck {
            target: target.to_string(),
            measured: format!("{a:.1} vs {b:.1} ({:+.1})", a - b),
            met: Some(a >= b),
        },
        _ => TargetCheck {
            target: target.to_string(),
            measured: "not run".to_string(),
            met: None,
        },
    }
}

pub fn check(inputs: &TargetInputs<'_>) -> Vec<TargetCheck> {
    let ratio_target = format!(
        "RPN top-16 best-proposal Success ≥ {PROPOSAL_RATIO} × KF-147 best-proposal Success"
    );
    let ratio = match (best_success(inputs.rpn16), best_success(inputs.kf147)) {
        (Some(r), Some(k)) if k > 0.0 => TargetCheck {
            target: ratio_target,
            measured: format!("{r:.1} vs {k:.1}: {:.2}×", r / k),
            met: Some(r >= PROPOSAL_RATIO * k),
        },
        _ => TargetCheck {
            target: ratio_target,
            measured: "not run".to_string(),
            met: None,
        },
    };
    let latency_target =
        format!("p50 per-frame latency at top-16 ≤ {LATENCY_P50_MS} ms (one tracker, 2 threads)");
    let latency = match inputs.step_p50_ms {
        Some(ms) => TargetCheck {
            target: latency_target,
            measured: format!("{ms:.1} ms"),
            met: Some(ms <= LATENCY_P50_MS),
        },
        None => TargetCheck {
            target: latency_target,
            measured: "not measured".to_string(),
            met: None,
        },
    };
    vec![
        ratio,
        versus(
            "RPN top-16 + 3D Siamese Success ≥ KF-147 + 3D Siamese Success",
            inputs.rpn16.and_then(|s| s.success),
            inputs.kf147.and_then(|s| s.success),
        ),
        versus(
            "RPN top-16 + 3D Siamese Precision ≥ KF-147 + 3D Siamese Precision",
            inputs.rpn16.and_then(|s| s.precision),
            inputs.kf147.and_then(|s| s.precision),
        ),
        latency,
    ]
}

/// The report's table of the checks.
pub fn markdown(checks: &[TargetCheck]) -> String {
    let mut md = String::from("| Target | Measured | Met |\n|---|---|---|\n");
    for c in checks {
        let met = match c.met {
            Some(true) => "yes",
            Some(false) => "**no**",
            None => "–",
        };
        // `write!` into a String cannot fail.
        let _ = writeln!(md, "| {} | {} | {met} |", c.target, c.measured);
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::summary::Scores;

    fn summary(success: f64, precision: f64, best_success: f64) -> ClassSummary {
        ClassSummary {
            success: Some(success),
            precision: Some(precision),
            best_proposal: Some(Scores {
                success: Some(best_success),
                precision: Some(best_success),
            }),
            frames: 100,
            tracklets: 1,
            failed_frames: 0,
            fps: None,
            success_curve: None,
            precision_curve: None,
            by_distance: Vec::new(),
            by_points: Vec::new(),
            by_occlusion: Vec::new(),
            lost_detection: None,
            lost: None,
            without_reacquisition: None,
        }
    }

    #[test]
    fn each_target_is_judged_on_its_own_figures() {
        let (rpn, kf) = (summary(31.9, 41.3, 35.4), summary(20.1, 43.0, 30.0));
        let checks = check(&TargetInputs {
            rpn16: Some(&rpn),
            kf147: Some(&kf),
            step_p50_ms: Some(24.5),
        });
        let met: Vec<Option<bool>> = checks.iter().map(|c| c.met).collect();
        // 35.4 / 30.0 = 1.18 < 1.25; Success leads, Precision trails; 24.5 ms ≤ 30.
        assert_eq!(met, [Some(false), Some(true), Some(false), Some(true)]);
        assert_eq!(checks[0].measured, "35.4 vs 30.0: 1.18×");
        assert_eq!(checks[2].measured, "41.3 vs 43.0 (-1.7)");
        let md = markdown(&checks);
        assert_eq!(md.matches("**no**").count(), 2, "{md}");
    }

    #[test]
    fn missing_runs_are_unjudged_not_failed() {
        let rpn = summary(31.9, 41.3, 37.5);
        let checks = check(&TargetInputs {
            rpn16: Some(&rpn),
            kf147: None,
            step_p50_ms: None,
        });
        assert!(checks.iter().all(|c| c.met.is_none()), "{checks:?}");
        assert_eq!(checks[3].measured, "not measured");
    }
}
