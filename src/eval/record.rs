//! One evaluated frame: the unit the runner produces, `frames.jsonl` stores, and the summary
//! pools. A remote client that produces the same records gets byte-identical reports.

use serde::{Deserialize, Serialize};

use crate::geometry::{Box3, iou3d};
use crate::kitti::ObjectClass;
use crate::tracker::TrackState;

/// The result of one frame of one tracklet (one line of `frames.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    pub scene: u32,
    pub track_id: i64,
    pub class: ObjectClass,
    pub frame: u32,
    /// Ground truth, `[x, y, z, l, w, h, yaw]`, velodyne frame.
    pub gt: [f64; 7],
    /// The tracker's box (the ground truth on a tracklet's first frame; the last good box on a
    /// frame where the tracker failed).
    pub pred: [f64; 7],
    /// Protocol 3D IoU of `pred` with `gt` (boxes span `[c − h, c]`).
    pub iou3d: f64,
    /// 3D distance between the box centres, metres.
    pub distance: f64,
    /// The chosen candidate's score; `None` on the first frame and on failed frames.
    pub score: Option<f64>,
    /// How many candidates the tracker scored (0 on the first frame).
    pub candidates: usize,
    /// Wall time of the tracker call for this frame (`start` on the first frame, `step` after).
    pub latency_ms: f64,
    /// Present when the evaluation was asked for it (`--best-proposal`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_proposal: Option<BestProposal>,
    /// The frame's best candidates with their scores, best first; present when the evaluation
    /// was asked for them (`--top-candidates`, `--render-worst`), so pictures can show them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_candidates: Option<Vec<ScoredBox>>,
    /// Ground-truth box points in this frame.
    pub num_points: usize,
    /// KITTI occlusion level of the label (0 visible … 3 unknown).
    pub occluded: i32,
    /// Distance of the ground-truth centre from the sensor, metres.
    pub range: f64,
    /// Why the tracker failed on this frame, if it did.
    pub error: Option<String>,
    /// The calibrated probability that `pred` is on the target; null on the first frame, on
    /// failed frames and without a calibration for the class and settings.
    #[serde(default)]
    pub confidence: Option<f64>,
    /// The track's state after this frame (TRACKING, LOST, REACQUIRED).
    #[serde(default)]
    pub state: TrackState,
    /// The confidence's features (`tracker::FEATURE_NAMES` order); only with `--features`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<Vec<f64>>,
}

/// A candidate box and the scorer's score of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoredBox {
    #[serde(rename = "box")]
    pub bbox: [f64; 7],
    pub score: f64,
}

impl ScoredBox {
    /// The `k` best of `candidates` scored `scores` (one to one), best first.
    pub fn best(candidates: &[Box3], scores: &[f32], k: usize) -> Vec<ScoredBox> {
        let mut all: Vec<ScoredBox> = candidates
            .iter()
            .zip(scores)
            .map(|(b, s)| ScoredBox {
                bbox: b.to_array(),
                score: f64::from(*s),
            })
            .collect();
        all.sort_by(|a, b| b.score.total_cmp(&a.score));
        all.truncate(k);
        all
    }
}

/// The candidate closest to the ground truth: what a perfect scorer would have picked, so the
/// proposals' quality can be told apart from the scorer's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestProposal {
    #[serde(rename = "box")]
    pub bbox: [f64; 7],
    pub iou3d: f64,
    pub distance: f64,
}

impl BestProposal {
    /// The candidate of highest protocol IoU with `gt` (the first one on ties); `None` when
    /// there are no candidates.
    pub fn among(candidates: &[Box3], gt: &Box3) -> Option<BestProposal> {
        let mut best: Option<(f64, &Box3)> = None;
        for c in candidates {
            let iou = iou3d(c, gt);
            if best.is_none_or(|(b, _)| iou > b) {
                best = Some((iou, c));
            }
        }
        best.map(|(iou, c)| BestProposal::of(c, gt, iou))
    }

    /// `bbox` as the best proposal, when it is the only one there is (the first frame's ground
    /// truth, or the kept box of a failed frame).
    pub fn single(bbox: &Box3, gt: &Box3) -> BestProposal {
        BestProposal::of(bbox, gt, iou3d(bbox, gt))
    }

    fn of(bbox: &Box3, gt: &Box3, iou: f64) -> BestProposal {
        BestProposal {
            bbox: bbox.to_array(),
            iou3d: iou,
            distance: bbox.center_distance(gt),
        }
    }
}

/// Sort key of the record order: (class, scene, track_id, frame).
pub fn record_order(r: &FrameRecord) -> (ObjectClass, u32, i64, u32) {
    (r.class, r.scene, r.track_id, r.frame)
}
