//! How well a run knew when its target was lost: the confidence's AUROC and expected
//! calibration error against "on target" (3D IoU ≥ `[lost]` on_target_iou), the share of frames
//! flagged LOST, and how many frames each LOST episode took to be REACQUIRED.

use serde::{Deserialize, Serialize};

use super::record::FrameRecord;
use crate::tracker::TrackState;

/// Equal-width confidence bins of the expected calibration error.
pub const ECE_BINS: usize = 10;

/// Area under the ROC curve of `scores` ranking the `labels` true above the false ones (ties
/// count half: the Mann–Whitney statistic); None unless both kinds are present.
pub fn auroc(scores: &[f64], labels: &[bool]) -> Option<f64> {
    let positives = labels.iter().filter(|&&l| l).count();
    let negatives = labels.len() - positives;
    if positives == 0 || negatives == 0 || scores.len() != labels.len() {
        return None;
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    // Mid-ranks over runs of equal scores.
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && scores[order[j + 1]] == scores[order[i]] {
            j += 1;
        }
        let mid = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += mid * order[i..=j].iter().filter(|&&k| labels[k]).count() as f64;
        i = j + 1;
    }
    let p = positives as f64;
    Some((rank_sum - p * (p + 1.0) / 2.0) / (p * negatives as f64))
}

/// Expected calibration error: the frame-weighted mean, over [`ECE_BINS`] equal-width bins of
/// the predicted probability, of |mean prediction − share on target|; None for no frames.
pub fn ece(probabilities: &[f64], labels: &[bool]) -> Option<f64> {
    if probabilities.is_empty() || probabilities.len() != labels.len() {
        return None;
    }
    let mut bins = [(0usize, 0.0f64, 0usize); ECE_BINS];
    for (&p, &l) in probabilities.iter().zip(labels) {
        let b = ((p * ECE_BINS as f64) as usize).min(ECE_BINS - 1);
        bins[b].0 += 1;
        bins[b].1 += p;
        bins[b].2 += usize::from(l);
    }
    let n = probabilities.len() as f64;
    Some(
        bins.iter()
            .filter(|b| b.0 > 0)
            .map(|&(count, sum, on)| {
                let c = count as f64;
                c / n * (sum / c - on as f64 / c).abs()
            })
            .sum(),
    )
}

/// The confidence against the truth on a class's tracked frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LostDetection {
    pub auroc: Option<f64>,
    pub ece: Option<f64>,
    /// Tracked frames with a confidence, and the share of them on target.
    pub frames: usize,
    pub on_target_share: Option<f64>,
}

/// The frames of one class whose confidence is known, with whether each is on target.
fn judged(records: &[&FrameRecord], on_target_iou: f64) -> (Vec<f64>, Vec<bool>) {
    records
        .iter()
        .filter_map(|r| r.confidence.map(|c| (c, r.iou3d >= on_target_iou)))
        .unzip()
}

/// [`LostDetection`] of `records`; None when no frame has a confidence (no calibration).
pub fn lost_detection(records: &[&FrameRecord], on_target_iou: f64) -> Option<LostDetection> {
    let (confidence, on_target) = judged(records, on_target_iou);
    if confidence.is_empty() {
        return None;
    }
    let on = on_target.iter().filter(|&&l| l).count();
    Some(LostDetection {
        auroc: auroc(&confidence, &on_target),
        ece: ece(&confidence, &on_target),
        frames: confidence.len(),
        on_target_share: Some(on as f64 / on_target.len() as f64),
    })
}

/// The states of a class's frames and its LOST episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LostEpisodes {
    /// Share of all frames (first frames included) whose state is LOST.
    pub lost_share: f64,
    pub lost_frames: usize,
    /// Of the LOST frames, the share whose box is in fact off target.
    pub lost_off_target: Option<f64>,
    /// Of the frames off target, the share flagged LOST.
    pub off_target_lost: Option<f64>,
    /// Times a track went LOST; how many came back (REACQUIRED) before the tracklet ended.
    pub episodes: usize,
    pub reacquired: usize,
    /// Of the REACQUIRED frames, the share on target.
    pub reacquired_on_target: Option<f64>,
    /// Frames from going LOST to REACQUIRED, over the episodes that came back.
    pub frames_to_reacquire: Option<Spread>,
    /// Median step latency (ms) of the tracked frames that followed a LOST frame (searched
    /// wider when re-acquisition is on) and of the others.
    pub latency_p50_after_lost: Option<f64>,
    pub latency_p50_tracking: Option<f64>,
}

/// A few order statistics of a distribution of frame counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub p50: f64,
    pub p90: f64,
    pub max: f64,
    pub mean: f64,
}

impl Spread {
    /// None for no values; percentiles by the nearest rank.
    pub fn of(values: &[usize]) -> Option<Spread> {
        let mut v: Vec<usize> = values.to_vec();
        v.sort_unstable();
        let last = *v.last()?;
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1] as f64;
        Some(Spread {
            p50: rank(0.5),
            p90: rank(0.9),
            max: last as f64,
            mean: v.iter().sum::<usize>() as f64 / v.len() as f64,
        })
    }
}

/// [`LostEpisodes`] of one class's records (sorted by tracklet and frame, as the runner
/// writes them).
pub fn lost_episodes(records: &[&FrameRecord], on_target_iou: f64) -> LostEpisodes {
    let on = |r: &FrameRecord| r.iou3d >= on_target_iou;
    let share = |part: usize, of: usize| (of > 0).then(|| part as f64 / of as f64);
    let lost: Vec<&&FrameRecord> = records
        .iter()
        .filter(|r| r.state == TrackState::Lost)
        .collect();
    let off = records.iter().filter(|r| !on(r)).count();
    let off_lost = lost.iter().filter(|r| !on(r)).count();
    let found: Vec<&&FrameRecord> = records
        .iter()
        .filter(|r| r.state == TrackState::Reacquired)
        .collect();
    let (mut episodes, mut durations) = (0, Vec::new());
    let mut since: Option<usize> = None;
    for (i, r) in records.iter().enumerate() {
        let new_tracklet =
            i == 0 || (records[i - 1].scene, records[i - 1].track_id) != (r.scene, r.track_id);
        if new_tracklet {
            since = None;
        }
        match r.state {
            TrackState::Lost if since.is_none() => {
                episodes += 1;
                since = Some(i);
            }
            TrackState::Reacquired => {
                if let Some(start) = since.take() {
                    durations.push(i - start);
                }
            }
            _ => {}
        }
    }
    let (after_lost, tracking) = latencies_by_state(records);
    LostEpisodes {
        lost_share: share(lost.len(), records.len()).unwrap_or(0.0),
        lost_frames: lost.len(),
        lost_off_target: share(off_lost, lost.len()),
        off_target_lost: share(off_lost, off),
        episodes,
        reacquired: durations.len(),
        reacquired_on_target: share(found.iter().filter(|r| on(r)).count(), found.len()),
        frames_to_reacquire: Spread::of(&durations),
        latency_p50_after_lost: median(after_lost),
        latency_p50_tracking: median(tracking),
    }
}

/// The step latencies of the tracked frames, split by whether the frame before was LOST.
fn latencies_by_state(records: &[&FrameRecord]) -> (Vec<f64>, Vec<f64>) {
    let (mut after_lost, mut tracking) = (Vec::new(), Vec::new());
    for pair in records.windows(2) {
        let (before, r) = (pair[0], pair[1]);
        let same = (before.scene, before.track_id) == (r.scene, r.track_id);
        if !same || r.candidates == 0 {
            continue;
        }
        if before.state == TrackState::Lost {
            after_lost.push(r.latency_ms);
        } else {
            tracking.push(r.latency_ms);
        }
    }
    (after_lost, tracking)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auroc_is_the_mann_whitney_statistic_with_half_ties() {
        assert_eq!(
            auroc(&[0.1, 0.2, 0.8, 0.9], &[false, false, true, true]),
            Some(1.0)
        );
        assert_eq!(
            auroc(&[0.9, 0.8, 0.2, 0.1], &[false, false, true, true]),
            Some(0.0)
        );
        assert_eq!(auroc(&[0.5, 0.5], &[false, true]), Some(0.5));
        // One positive above two negatives and below one: 2 of 3 pairs.
        let a = auroc(&[0.1, 0.3, 0.5, 0.7], &[false, false, true, false]).unwrap();
        assert!((a - 2.0 / 3.0).abs() < 1e-12, "{a}");
        assert_eq!(auroc(&[0.1], &[true]), None);
    }

    #[test]
    fn ece_weighs_each_bins_gap_by_its_frames() {
        // Bin 0.9: predictions 0.95 twice, one on target (gap 0.45); bin 0.1: 0.15, off (0.15).
        let e = ece(&[0.95, 0.95, 0.15], &[true, false, false]).unwrap();
        assert!(
            (e - (2.0 / 3.0 * 0.45 + 1.0 / 3.0 * 0.15)).abs() < 1e-12,
            "{e}"
        );
        assert_eq!(ece(&[1.0, 0.0], &[true, false]), Some(0.0));
        assert_eq!(ece(&[], &[]), None);
    }

    #[test]
    fn spreads_use_nearest_ranks() {
        let s = Spread::of(&[5, 1, 3, 2, 4]).unwrap();
        assert_eq!((s.p50, s.p90, s.max, s.mean), (3.0, 5.0, 5.0, 3.0));
        assert!(Spread::of(&[]).is_none());
    }
}
