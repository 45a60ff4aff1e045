//! The model point cloud: the object's points accumulated over the tracklet in its canonical frame.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::Aggregation;
use crate::geometry::PointCloud;

/// Accumulates per-frame object crops (already in the canonical frame) by an [`Aggregation`]
/// policy:
///
/// - `First`: the first (ground-truth) frame's crop only.
/// - `Previous`: the latest result's crop only (after `start`, the first crop).
/// - `FirstAndPrevious`: first crop followed by the latest crop. Right after `start` the latest
///   crop *is* the first one, so it appears twice, as in Open3DSOT's `firstandprevious`.
/// - `All`: every crop so far (SC3D's default), bounded: a uniform reservoir sample of at most
///   `max_points` of all points ever added (Algorithm R with the tracker's seeded RNG). Below the
///   cap it is the exact concatenation in frame order.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelAggregator {
    policy: Aggregation,
    max_points: usize,
    first: PointCloud,
    previous: PointCloud,
    reservoir: PointCloud,
    /// Points offered to the reservoir so far (Algorithm R's counter).
    seen: u64,
    model: PointCloud,
}

impl ModelAggregator {
    pub fn new(policy: Aggregation, max_points: usize) -> Self {
        ModelAggregator {
            policy,
            max_points,
            first: PointCloud::default(),
            previous: PointCloud::default(),
            reservoir: PointCloud::default(),
            seen: 0,
            model: PointCloud::default(),
        }
    }

    /// Starts a tracklet from the first frame's crop.
    pub fn start(&mut self, first_crop: PointCloud, rng: &mut ChaCha8Rng) {
        self.reservoir = PointCloud::default();
        self.seen = 0;
        // Only the crops the policy reads are kept: a track's snapshot holds nothing else.
        let (first, previous) = match self.policy {
            Aggregation::All => {
                self.offer_all(&first_crop, rng);
                (PointCloud::default(), PointCloud::default())
            }
            Aggregation::First => (first_crop, PointCloud::default()),
            Aggregation::Previous => (PointCloud::default(), first_crop),
            Aggregation::FirstAndPrevious => (first_crop.clone(), first_crop),
        };
        self.first = first;
        self.previous = previous;
        self.rebuild();
    }

    /// Adds the latest result's crop.
    pub fn update(&mut self, crop: PointCloud, rng: &mut ChaCha8Rng) {
        match self.policy {
            Aggregation::All => self.offer_all(&crop, rng),
            Aggregation::First => {}
            Aggregation::Previous | Aggregation::FirstAndPrevious => self.previous = crop,
        }
        self.rebuild();
    }

    /// The aggregator of a restored track: `first`, `previous` and the reservoir (`seen` points
    /// offered to it so far) as [`ModelAggregator::parts`] gave them.
    pub(super) fn restore(
        policy: Aggregation,
        max_points: usize,
        parts: ModelParts,
    ) -> ModelAggregator {
        let mut m = ModelAggregator {
            policy,
            max_points,
            first: parts.first,
            previous: parts.previous,
            reservoir: parts.reservoir,
            seen: parts.seen,
            model: PointCloud::default(),
        };
        m.rebuild();
        m
    }

    /// What [`ModelAggregator::restore`] needs: the model itself is rebuilt from these.
    pub(super) fn parts(&self) -> ModelParts {
        ModelParts {
            first: self.first.clone(),
            previous: self.previous.clone(),
            reservoir: self.reservoir.clone(),
            seen: self.seen,
        }
    }

    pub fn model(&self) -> &PointCloud {
        &self.model
    }

    fn offer_all(&mut self, crop: &PointCloud, rng: &mut ChaCha8Rng) {
        for p in &crop.points {
            if self.reservoir.len() < self.max_points {
                self.reservoir.points.push(*p);
            } else {
                let j = rng.random_range(0..=self.seen);
                if (j as usize) < self.max_points {
                    self.reservoir.points[j as usize] = *p;
                }
            }
            self.seen += 1;
        }
    }

    fn rebuild(&mut self) {
        self.model = match self.policy {
            Aggregation::First => self.first.clone(),
            Aggregation::Previous => self.previous.clone(),
            Aggregation::FirstAndPrevious => {
                let mut points = self.first.points.clone();
                points.extend_from_slice(&self.previous.points);
                PointCloud { points }
            }
            Aggregation::All => self.reservoir.clone(),
        };
    }
}

/// The stored part of a [`ModelAggregator`].
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct ModelParts {
    pub(super) first: PointCloud,
    pub(super) previous: PointCloud,
    pub(super) reservoir: PointCloud,
    pub(super) seen: u64,
}
