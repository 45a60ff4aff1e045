//! The RPN anchors, the mirror of `training/bevtrack_train/anchors.py` (its module docstring is
//! the specification): index a = k·S² + i·S + j (angle k, score-map row i = canonical x, column
//! j = canonical y), centre ((i − S//2)·stride·cell, (j − S//2)·stride·cell), regression
//! δ_fwd·l, δ_lat·w in the reference box's canonical frame; proposals ranked by
//! (1 − w)·prob + w·window with SiamRPN's cosine (Hanning) window.

use super::config::RpnConfig;
use crate::bev::BevConfig;

/// Every anchor's canonical centre and yaw, indexed as the network outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct Anchors {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub yaw: Vec<f64>,
    pub score_size: usize,
    pub anchor_count: usize,
}

impl Anchors {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Anchor `a` moved by its regression: `reg` is one (2K, S, S) output, row-major, channel
    /// 2k = δ_fwd, 2k + 1 = δ_lat; `length`, `width` the reference box's size. Returns canonical
    /// (x, y, yaw).
    pub fn decode(&self, reg: &[f32], a: usize, length: f64, width: f64) -> [f64; 3] {
        let plane = self.score_size * self.score_size;
        let (k, p) = (a / plane, a % plane);
        let d_fwd = reg[2 * k * plane + p] as f64;
        let d_lat = reg[(2 * k + 1) * plane + p] as f64;
        [
            self.x[a] + d_fwd * length,
            self.y[a] + d_lat * width,
            self.yaw[a],
        ]
    }
}

pub fn make_anchors(rpn: &RpnConfig, bev: &BevConfig) -> Anchors {
    let s = rpn.score_size;
    let step = rpn.stride_px as f64 * bev.cell_m();
    let offs: Vec<f64> = (0..s)
        .map(|i| (i as i64 - (s / 2) as i64) as f64 * step)
        .collect();
    let yaws = rpn.anchor_yaws_rad();
    let n = yaws.len() * s * s;
    let (mut x, mut y, mut yaw) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for &angle in &yaws {
        for &oi in &offs {
            for &oj in &offs {
                x.push(oi);
                y.push(oj);
                yaw.push(angle);
            }
        }
    }
    Anchors {
        x,
        y,
        yaw,
        score_size: s,
        anchor_count: yaws.len(),
    }
}

/// `numpy.hanning(m)`, in its own form (0.5 + 0.5·cos(π·n/(m − 1)) for n = 1 − m, 3 − m, …,
/// m − 1), which equals 0.5 − 0.5·cos(2πi/(m − 1)).
pub fn hanning(m: usize) -> Vec<f64> {
    match m {
        0 => Vec::new(),
        1 => vec![1.0],
        _ => (0..m)
            .map(|i| {
                let n = (1 - m as i64 + 2 * i as i64) as f64;
                0.5 + 0.5 * (std::f64::consts::PI * n / (m - 1) as f64).cos()
            })
            .collect(),
    }
}

/// The (A,) window: the outer product of the S-point Hanning window with itself, repeated for
/// every angle.
pub fn cosine_window(rpn: &RpnConfig) -> Vec<f64> {
    let h = hanning(rpn.score_size);
    let plane: Vec<f64> = h
        .iter()
        .flat_map(|a| h.iter().map(move |b| a * b))
        .collect();
    (0..rpn.anchor_count)
        .flat_map(|_| plane.iter().copied())
        .collect()
}

/// Anchor indices by windowed score (1 − w)·prob + w·window, best first; ties keep index order
/// (numpy's stable argsort of −score).
pub fn rank(cls_prob: &[f32], window: &[f64], window_influence: f64) -> Vec<usize> {
    let w = window_influence;
    let score: Vec<f64> = cls_prob
        .iter()
        .zip(window)
        .map(|(&p, &h)| (1.0 - w) * p as f64 + w * h)
        .collect();
    let mut order: Vec<usize> = (0..score.len()).collect();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]));
    order
}

/// Anchors, window and window influence together: score map → top proposals.
#[derive(Debug, Clone)]
pub struct ProposalRanker {
    pub anchors: Anchors,
    pub window: Vec<f64>,
    pub window_influence: f64,
    pub nms_radius_m: f64,
}

impl ProposalRanker {
    pub fn new(rpn: &RpnConfig, bev: &BevConfig) -> ProposalRanker {
        ProposalRanker {
            anchors: make_anchors(rpn, bev),
            window: cosine_window(rpn),
            window_influence: rpn.window_influence,
            nms_radius_m: rpn.nms_radius_m,
        }
    }

    /// The farthest an anchor sits from the search centre along either axis (m): how far one
    /// search window reaches, what a widened search spaces its windows by.
    pub fn reach_m(&self) -> f64 {
        self.anchors.x.iter().fold(0.0, |m: f64, x| m.max(x.abs()))
    }

    /// The top `count` anchors of one score map (cls_prob (K, S, S), reg (2K, S, S), row-major)
    /// with their decoded canonical (x, y, yaw) for a box of `length` × `width`, best first,
    /// skipping any whose centre lies within `nms_radius_m` of a better kept one (the mirror of
    /// `anchors.top_proposals` in Python).
    pub fn top(
        &self,
        cls_prob: &[f32],
        reg: &[f32],
        count: usize,
        length: f64,
        width: f64,
    ) -> Vec<(usize, [f64; 3])> {
        let r2 = self.nms_radius_m * self.nms_radius_m;
        let mut kept: Vec<(usize, [f64; 3])> = Vec::with_capacity(count);
        for a in rank(cls_prob, &self.window, self.window_influence) {
            if kept.len() == count {
                break;
            }
            let p = self.anchors.decode(reg, a, length, width);
            let suppressed = r2 > 0.0
                && kept.iter().any(|(_, q)| {
                    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
                    dx * dx + dy * dy <= r2
                });
            if !suppressed {
                kept.push((a, p));
            }
        }
        kept
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::learned::LearnedConfig;

    fn configs() -> (RpnConfig, BevConfig) {
        let c = LearnedConfig::from_config(&Config::load(None).expect("config")).expect("learned");
        (c.rpn, c.bev)
    }

    #[test]
    fn layout_matches_the_network_outputs() {
        let (rpn, bev) = configs();
        let a = make_anchors(&rpn, &bev);
        let s = rpn.score_size;
        assert_eq!(a.len(), rpn.anchor_count * s * s);
        let step = rpn.stride_px as f64 * bev.cell_m();
        let centre = (s / 2) * s + s / 2;
        assert_eq!((a.x[centre], a.y[centre]), (0.0, 0.0));
        // One row down is +step in canonical x, one column right +step in y.
        assert!((a.x[centre + s] - step).abs() < 1e-12 && a.y[centre + s] == 0.0);
        assert!((a.y[centre + 1] - step).abs() < 1e-12 && a.x[centre + 1] == 0.0);
        // Angle k starts at k·S².
        let yaws = rpn.anchor_yaws_rad();
        assert_eq!(a.yaw[2 * s * s + 5], yaws[2]);
        assert!(a.yaw[0] < 0.0 && a.yaw[a.len() - 1] > 0.0);
    }

    #[test]
    fn decode_scales_offsets_by_the_box_size_per_angle() {
        let (rpn, bev) = configs();
        let a = make_anchors(&rpn, &bev);
        let s2 = rpn.score_size * rpn.score_size;
        let mut reg = vec![0.0f32; 2 * rpn.anchor_count * s2];
        let idx = 3 * s2 + 40;
        reg[6 * s2 + 40] = 0.5; // angle 3, δ_fwd
        reg[7 * s2 + 40] = -0.25; // angle 3, δ_lat
        let [x, y, yaw] = a.decode(&reg, idx, 4.0, 2.0);
        assert!((x - (a.x[idx] + 2.0)).abs() < 1e-6);
        assert!((y - (a.y[idx] - 0.5)).abs() < 1e-6);
        assert_eq!(yaw, a.yaw[idx]);
        // The same position at another angle has no offset.
        assert_eq!(a.decode(&reg, 40, 4.0, 2.0), [a.x[40], a.y[40], a.yaw[40]]);
    }

    #[test]
    fn hanning_matches_the_closed_form_and_peaks_at_the_centre() {
        for m in [2usize, 5, 17] {
            let h = hanning(m);
            for (i, v) in h.iter().enumerate() {
                let closed =
                    0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / (m - 1) as f64).cos();
                assert!((v - closed).abs() < 1e-12, "m {m} i {i}");
            }
            assert!(h[0].abs() < 1e-12 && h[m - 1].abs() < 1e-12);
        }
        assert_eq!(hanning(1), vec![1.0]);
        let h = hanning(17);
        assert!((h[8] - 1.0).abs() < 1e-12 && h[7] < 1.0 && (h[7] - h[9]).abs() < 1e-15);
        let (rpn, _) = configs();
        let w = cosine_window(&rpn);
        let s = rpn.score_size;
        assert_eq!(w.len(), rpn.anchors());
        assert!((w[(s / 2) * s + s / 2] - 1.0).abs() < 1e-12);
        assert_eq!(w[3 * s + 4], w[s * s + 3 * s + 4]);
        assert!((w[3 * s + 4] - h[3] * h[4]).abs() < 1e-15);
    }

    #[test]
    fn nms_keeps_proposals_apart_and_reaches_the_count() {
        let (mut rpn, bev) = configs();
        rpn.window_influence = 0.0;
        let s = rpn.score_size;
        let s2 = s * s;
        let mut cls = vec![0.1f32; rpn.anchors()];
        let centre = (s / 2) * s + s / 2;
        for k in 0..rpn.anchor_count {
            cls[k * s2 + centre] = 0.9 - 0.01 * k as f32;
        }
        let far = 2 * s + 2;
        cls[far] = 0.5;
        let reg = vec![0.0f32; 2 * rpn.anchors()];
        let plain = ProposalRanker::new(&rpn, &bev);
        let top = plain.top(&cls, &reg, 5, 4.0, 1.6);
        // Without suppression the top 5 are one place at its five angles.
        assert!(top.iter().all(|(a, _)| a % s2 == centre));
        rpn.nms_radius_m = 1.0;
        let nms = ProposalRanker::new(&rpn, &bev);
        let top = nms.top(&cls, &reg, 16, 4.0, 1.6);
        assert_eq!(top.len(), 16);
        assert_eq!((top[0].0, top[1].0), (centre, far));
        for (i, (_, p)) in top.iter().enumerate() {
            for (_, q) in &top[..i] {
                assert!((p[0] - q[0]).hypot(p[1] - q[1]) > 1.0, "{p:?} near {q:?}");
            }
        }
    }

    #[test]
    fn rank_is_by_windowed_score_with_stable_ties() {
        let window = vec![0.0, 1.0, 0.0, 0.5];
        // Without the window: 2 (0.9) then the tie 0/3 (0.5) in index order, then 1.
        assert_eq!(rank(&[0.5, 0.1, 0.9, 0.5], &window, 0.0), vec![2, 0, 3, 1]);
        // w = 0.5: scores 0.25, 0.55, 0.45, 0.5.
        assert_eq!(rank(&[0.5, 0.1, 0.9, 0.5], &window, 0.5), vec![1, 3, 2, 0]);
        // w = 1: the window alone; ties 0/2 keep index order.
        assert_eq!(rank(&[0.5, 0.1, 0.9, 0.5], &window, 1.0), vec![1, 3, 0, 2]);
    }
}
