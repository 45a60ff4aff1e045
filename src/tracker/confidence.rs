//! The per-step confidence that the box is still on the target: a few features of the step
//! (how well the best candidate matches the model, how the candidates agree, how many points the
//! box holds, whether the motion is smooth) mapped to a probability by a [`Calibration`] fitted
//! on a validation split (`bevtrack calibrate`). The coefficients are data, one file per class,
//! tracker settings and model set, never constants here: a scorer's scores mean different things
//! under different settings and models.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::TrackerOptions;
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};

/// The features, in the order of a [`Features`] vector and of a calibration's coefficients.
pub const FEATURE_NAMES: [&str; 14] = [
    "score",
    "score_mean",
    "score_drop",
    "proposal_score",
    "spread_m",
    "log_points",
    "points_ratio",
    "motion_change_m",
    "log_frames",
    "score_ema",
    "proposal_ema",
    "points_drop",
    "z_spread_m",
    "above_share",
];

/// Number of features.
pub const FEATURE_COUNT: usize = FEATURE_NAMES.len();

/// One step's features (see [`FEATURE_NAMES`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Features(pub [f64; FEATURE_COUNT]);

/// What one step saw, as the features need it.
pub struct Evidence<'a> {
    pub scores: &'a [f32],
    pub candidates: &'a [Box3],
    /// The generator's own score of each candidate, when it has one.
    pub proposal_scores: Option<&'a [f32]>,
    pub best: usize,
    /// How many candidates a usual step has (the tracker's candidate count): a widened step's
    /// features look at that many around the chosen box.
    pub usual: usize,
    /// The box the tracker moved from and the one it moved to.
    pub previous: &'a Box3,
    pub pred: &'a Box3,
    /// The frame's points in the chosen box's crop, in its canonical frame.
    pub crop: &'a PointCloud,
}

/// The running part of the features: the score history, the last motion, the first frame's
/// point count.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FeatureState {
    pub(super) score_mean: Option<f64>,
    pub(super) proposal_mean: Option<f64>,
    pub(super) points_mean: Option<f64>,
    pub(super) last_motion: Option<[f64; 2]>,
    pub(super) first_points: usize,
    pub(super) frames: u64,
}

/// The mean score and the RMS distance from the chosen box of the `ev.usual` candidates
/// nearest to it: every candidate of a usual step, and of a widened one the chosen box's
/// neighbourhood, so that a widened step's features stay those the calibration saw.
fn neighbourhood(ev: &Evidence<'_>) -> (f64, f64) {
    let d2 = |c: &Box3| (c.x - ev.pred.x).powi(2) + (c.y - ev.pred.y).powi(2);
    let mut near: Vec<(f64, f32)> = ev
        .candidates
        .iter()
        .zip(ev.scores)
        .map(|(c, &s)| (d2(c), s))
        .collect();
    let k = ev.usual.clamp(1, near.len().max(1));
    if near.len() > k {
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.truncate(k);
    }
    let n = near.len().max(1) as f64;
    let mean = near.iter().map(|&(_, s)| f64::from(s)).sum::<f64>() / n;
    let spread = (near.iter().map(|&(d, _)| d).sum::<f64>() / n).sqrt();
    (mean, spread)
}

/// The running mean `m` moved towards `x` by `weight` (started at `x`).
fn ema(m: &mut Option<f64>, x: f64, weight: f64) -> f64 {
    let before = m.unwrap_or(x);
    *m = Some(before + weight * (x - before));
    before
}

/// How the crop's points stand up: their height spread (m), and the share of them more than
/// `ABOVE_GROUND_M` above the box's floor (a box on bare ground holds ground points only).
fn vertical(crop: &PointCloud, box_height: f64) -> (f64, f64) {
    if crop.len() < 2 {
        return (0.0, 0.0);
    }
    let n = crop.len() as f64;
    let mean = crop.points.iter().map(|p| f64::from(p[2])).sum::<f64>() / n;
    let var = crop
        .points
        .iter()
        .map(|p| (f64::from(p[2]) - mean).powi(2))
        .sum::<f64>()
        / n;
    let floor = -0.5 * box_height + ABOVE_GROUND_M;
    let above = crop
        .points
        .iter()
        .filter(|p| f64::from(p[2]) > floor)
        .count();
    (var.sqrt(), above as f64 / n)
}

/// Height above the box's floor from which a point counts as standing up (m): above the
/// ground's spread and the labels' few centimetres of slack.
const ABOVE_GROUND_M: f64 = 0.3;

impl FeatureState {
    /// A new tracklet whose first (ground-truth) crop holds `first_points` points.
    pub fn start(first_points: usize) -> Self {
        FeatureState {
            first_points,
            ..FeatureState::default()
        }
    }

    /// The features of one step; the history moves on by it (`ema_weight`: `[lost]`
    /// `score_ema_weight`).
    pub fn next(&mut self, ev: &Evidence<'_>, ema_weight: f64) -> Features {
        let score = f64::from(ev.scores[ev.best]);
        let (score_mean, spread) = neighbourhood(ev);
        let history = ema(&mut self.score_mean, score, ema_weight);
        let proposal = ev
            .proposal_scores
            .and_then(|p| p.get(ev.best))
            .map_or(0.0, |&p| f64::from(p));
        let points = ev.crop.len() as f64;
        let log_points = (1.0 + points).ln();
        let motion = [ev.pred.x - ev.previous.x, ev.pred.y - ev.previous.y];
        let change = self.last_motion.map_or(0.0, |m| {
            ((motion[0] - m[0]).powi(2) + (motion[1] - m[1]).powi(2)).sqrt()
        });
        self.frames += 1;
        self.last_motion = Some(motion);
        ema(&mut self.proposal_mean, proposal, ema_weight);
        let points_before = ema(&mut self.points_mean, log_points, ema_weight);
        let (z_spread, above) = vertical(ev.crop, ev.pred.h);
        Features([
            score,
            score_mean,
            history - score,
            proposal,
            spread,
            log_points,
            ((1.0 + points) / (1.0 + self.first_points as f64)).ln(),
            change,
            (1.0 + self.frames as f64).ln(),
            self.score_mean.unwrap_or(score),
            self.proposal_mean.unwrap_or(proposal),
            points_before - log_points,
            z_spread,
            above,
        ])
    }
}

/// Calibration files are a few hundred bytes; a bigger file is not one.
pub const MAX_CALIBRATION_BYTES: u64 = 1 << 20;

/// Knots of a calibration's map at most (an isotonic fit of a few thousand frames has tens).
pub const MAX_MAP_KNOTS: usize = 4096;

/// The current calibration file format.
pub const CALIBRATION_FORMAT: u32 = 1;

/// A logistic model of "on target" over standardised features, fitted by `bevtrack calibrate`
/// for one class, one set of tracker settings and one model set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub format: u32,
    /// The class it was fitted on.
    pub class: String,
    /// The tracker settings it was fitted under.
    pub tracker: TrackerOptions,
    /// sha256 of each graph the tracker ran (empty for a classical tracker).
    pub graphs: std::collections::BTreeMap<String, String>,
    /// `[lost]` on_target_iou at fitting time: what "on target" meant.
    pub on_target_iou: f64,
    pub features: Vec<String>,
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
    pub weights: Vec<f64>,
    pub bias: f64,
    /// The logit → probability map, as (logit, probability) knots of increasing logit,
    /// interpolated linearly and held flat beyond the ends (an isotonic fit); empty: the
    /// logistic function.
    #[serde(default)]
    pub map: Vec<[f64; 2]>,
    /// Where and how it was fitted, and how well it did there.
    pub fitted: FitInfo,
}

/// The provenance and validation figures of a calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitInfo {
    pub command: String,
    pub split: String,
    pub data_fingerprint: String,
    pub frames: usize,
    pub on_target_frames: usize,
    /// On the frames it was fitted on.
    pub auroc: Option<f64>,
    pub ece: Option<f64>,
    /// The L2 penalty chosen, and its leave-one-scene-out AUROC.
    #[serde(default)]
    pub l2: f64,
    #[serde(default)]
    pub cv_auroc: Option<f64>,
}

impl Calibration {
    /// The probability that a step of these features is on target.
    pub fn confidence(&self, features: &Features) -> f64 {
        let z = self.bias
            + features
                .0
                .iter()
                .zip(&self.mean)
                .zip(&self.scale)
                .zip(&self.weights)
                .map(|(((x, m), s), w)| w * (x - m) / s)
                .sum::<f64>();
        probability(&self.map, z)
    }

    /// Reads and checks a calibration file (`path` names it in every error).
    pub fn read(path: &Path) -> Result<Calibration> {
        let len = std::fs::metadata(path)
            .map_err(|e| Error::io(path, e))?
            .len();
        if len > MAX_CALIBRATION_BYTES {
            return Err(bad_file(
                path,
                format!("{len} bytes, more than a calibration's {MAX_CALIBRATION_BYTES}"),
            ));
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let calibration: Calibration =
            serde_json::from_str(&text).map_err(|e| bad_file(path, e.to_string()))?;
        calibration.validate().map_err(|why| bad_file(path, why))?;
        Ok(calibration)
    }

    /// Writes it as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::InvalidArgument(format!("cannot encode a calibration: {e}")))?;
        std::fs::write(path, text + "\n").map_err(|e| Error::io(path, e))
    }

    /// The format, the feature names and one finite coefficient of each kind per feature.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.format != CALIBRATION_FORMAT {
            return Err(format!(
                "format {} (this build reads format {CALIBRATION_FORMAT}); re-make it with \
                 `bevtrack calibrate`",
                self.format
            ));
        }
        if self.features != FEATURE_NAMES {
            return Err(format!(
                "features {:?}, this build computes {FEATURE_NAMES:?}; re-make it with \
                 `bevtrack calibrate`",
                self.features
            ));
        }
        for (name, v) in [
            ("mean", &self.mean),
            ("scale", &self.scale),
            ("weights", &self.weights),
        ] {
            if v.len() != FEATURE_COUNT || !v.iter().all(|x| x.is_finite()) {
                return Err(format!(
                    "`{name}` must hold {FEATURE_COUNT} finite numbers, got {v:?}"
                ));
            }
        }
        if let Some(s) = self.scale.iter().find(|&&s| s <= 0.0) {
            return Err(format!("`scale` values must be positive, got {s}"));
        }
        if !self.bias.is_finite() {
            return Err(format!("`bias` must be finite, got {}", self.bias));
        }
        if self.map.len() > MAX_MAP_KNOTS {
            return Err(format!(
                "`map` has {} knots, at most {MAX_MAP_KNOTS}",
                self.map.len()
            ));
        }
        let ordered = self
            .map
            .windows(2)
            .all(|w| w[0][0] < w[1][0] && w[0][1] <= w[1][1]);
        let in_range = self
            .map
            .iter()
            .all(|[z, p]| z.is_finite() && (0.0..=1.0).contains(p));
        if !(ordered && in_range) {
            return Err(
                "`map` must be [logit, probability] knots of increasing logit and \
                 non-decreasing probability in [0, 1]"
                    .to_string(),
            );
        }
        Ok(())
    }
}

/// `map`'s probability at logit `z` (the logistic function when `map` is empty).
pub fn probability(map: &[[f64; 2]], z: f64) -> f64 {
    let (Some(first), Some(last)) = (map.first(), map.last()) else {
        return 1.0 / (1.0 + (-z).exp());
    };
    if z <= first[0] {
        return first[1];
    }
    if z >= last[0] {
        return last[1];
    }
    let i = map.partition_point(|k| k[0] <= z);
    let ([z0, p0], [z1, p1]) = (map[i - 1], map[i]);
    p0 + (p1 - p0) * (z - z0) / (z1 - z0)
}

fn bad_file(path: &Path, why: String) -> Error {
    Error::invalid_file(path, format!("not a usable calibration file: {why}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evidence<'a>(
        scores: &'a [f32],
        candidates: &'a [Box3],
        previous: &'a Box3,
        crop: &'a PointCloud,
    ) -> Evidence<'a> {
        Evidence {
            scores,
            candidates,
            proposal_scores: None,
            best: 0,
            usual: candidates.len(),
            previous,
            pred: &candidates[0],
            crop,
        }
    }

    /// `n` points, the first `up` of them 1 m above the floor of a 1.5 m box.
    fn crop(n: usize, up: usize) -> PointCloud {
        PointCloud::new(
            (0..n)
                .map(|i| [0.0, 0.0, if i < up { 0.25 } else { -0.7 }, 0.0])
                .collect(),
        )
    }

    #[test]
    fn features_follow_the_score_history_the_spread_and_the_motion() {
        let b = |x: f64| Box3::new([x, 0.0, 0.0], [4.0, 1.8, 1.5], 0.0);
        let mut state = FeatureState::start(99);
        let cands = [b(1.0), b(4.0)];
        let f = state.next(&evidence(&[0.8, 0.2], &cands, &b(0.0), &crop(99, 33)), 0.5);
        assert_eq!(f.0[0], f64::from(0.8f32));
        assert!((f.0[1] - 0.5).abs() < 1e-6, "mean score {}", f.0[1]);
        assert_eq!(f.0[2], 0.0, "no history yet");
        assert!((f.0[4] - (4.5f64).sqrt()).abs() < 1e-9, "RMS of 0 and 3 m");
        assert!(f.0[6].abs() < 1e-12, "as many points as the first frame");
        assert_eq!(f.0[7], 0.0, "no earlier motion");
        assert!(
            (f.0[13] - 1.0 / 3.0).abs() < 1e-12,
            "a third stands up: {}",
            f.0[13]
        );
        assert!(f.0[12] > 0.4, "z spread {}", f.0[12]);
        // The score falls to 0.2 and the box jumps 5 m after moving 1 m.
        let cands = [b(6.0)];
        let f = state.next(&evidence(&[0.2], &cands, &b(1.0), &crop(9, 0)), 0.5);
        assert!((f.0[2] - 0.6).abs() < 1e-6, "drop from 0.8: {}", f.0[2]);
        assert!(
            (f.0[9] - 0.5).abs() < 1e-6,
            "running mean of 0.8 and 0.2: {}",
            f.0[9]
        );
        assert!((f.0[11] - ((100.0f64).ln() - (10.0f64).ln())).abs() < 1e-9);
        assert_eq!((f.0[12], f.0[13]), (0.0, 0.0), "flat ground");
        assert!((f.0[7] - 4.0).abs() < 1e-9, "motion changed by 4 m");
        assert!((f.0[6] - (0.1f64).ln()).abs() < 1e-9);
    }

    #[test]
    fn a_calibration_applies_its_logistic_model_and_bad_files_are_named() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut c = Calibration {
            format: CALIBRATION_FORMAT,
            class: "Car".into(),
            tracker: TrackerOptions {
                search: super::super::SearchKind::Kalman,
                candidates: 147,
                aggregation: super::super::Aggregation::All,
                scorer: super::super::ScorerKind::Chamfer,
            },
            graphs: Default::default(),
            on_target_iou: 0.3,
            features: FEATURE_NAMES.iter().map(|s| s.to_string()).collect(),
            mean: vec![0.5; FEATURE_COUNT],
            scale: vec![0.25; FEATURE_COUNT],
            weights: [vec![2.0], vec![0.0; FEATURE_COUNT - 1]].concat(),
            bias: 0.0,
            map: Vec::new(),
            fitted: FitInfo {
                command: "t".into(),
                split: "val".into(),
                data_fingerprint: "x".into(),
                frames: 1,
                on_target_frames: 1,
                auroc: None,
                ece: None,
                l2: 0.0,
                cv_auroc: None,
            },
        };
        let mut f = Features::default();
        f.0[0] = 0.5;
        assert!((c.confidence(&f) - 0.5).abs() < 1e-12);
        f.0[0] = 0.75;
        assert!((c.confidence(&f) - 1.0 / (1.0 + (-2.0f64).exp())).abs() < 1e-12);
        // An isotonic map replaces the logistic function: flat beyond its ends, linear between.
        c.map = vec![[-1.0, 0.1], [1.0, 0.5], [3.0, 0.9]];
        f.0[0] = 0.5;
        assert!(
            (c.confidence(&f) - 0.3).abs() < 1e-12,
            "logit 0 → halfway from 0.1 to 0.5"
        );
        f.0[0] = 5.0;
        assert_eq!(c.confidence(&f), 0.9);
        let path = dir.path().join("c/Car/x.json");
        c.write(&path).expect("write");
        assert_eq!(Calibration::read(&path).expect("read back"), c);
        c.map = vec![[1.0, 0.5], [0.0, 0.6]];
        c.write(&path).expect("write");
        let e = Calibration::read(&path).unwrap_err().to_string();
        assert!(e.contains("`map`"), "{e}");
        c.map.clear();
        c.scale[3] = 0.0;
        c.write(&path).expect("write");
        let e = Calibration::read(&path).unwrap_err().to_string();
        assert!(e.contains("x.json") && e.contains("scale"), "{e}");
        std::fs::write(&path, "{}").expect("write");
        let e = Calibration::read(&path).unwrap_err().to_string();
        assert!(e.contains("x.json") && e.contains("missing field"), "{e}");
    }
}
