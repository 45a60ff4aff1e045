//! TEMPORARY: a stand-in for `crate::tracker::{SingleObjectTracker, TrackerOptions, SearchKind,
//! Aggregation, TrackerConfig}` with exactly the documented API, so the service builds and its
//! tests run before the tracker branch lands on `main`. It "tracks" by moving the box to the
//! centroid of the points near it. Delete this file once `crate::tracker` has the real types.

use crate::config::Config;
use crate::geometry::{Box3, PointCloud};
use crate::tracker::StepOutput;

#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
pub enum SearchKind {
    Exhaustive,
    Kalman,
    Particle,
}

#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
pub enum Aggregation {
    Previous,
    First,
    FirstAndPrevious,
    #[default]
    All,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackerOptions {
    pub search: SearchKind,
    pub candidates: usize,
    pub aggregation: Aggregation,
}

#[derive(Debug, Clone)]
pub struct TrackerConfig;

impl TrackerConfig {
    pub fn from_app(_config: &Config) -> TrackerConfig {
        TrackerConfig
    }
}

pub struct SingleObjectTracker {
    last: Box3,
    model: PointCloud,
}

impl SingleObjectTracker {
    pub fn new(_config: &TrackerConfig, _options: &TrackerOptions) -> crate::Result<Self> {
        Ok(SingleObjectTracker {
            last: Box3::new([0.0; 3], [1.0; 3], 0.0),
            model: PointCloud { points: Vec::new() },
        })
    }

    pub fn start(&mut self, first_box: &Box3, first_frame: &PointCloud, _seed: u64) {
        self.last = *first_box;
        self.model = first_frame.crop(first_box, 1.25);
    }

    pub fn step(
        &mut self,
        frame: &PointCloud,
        _oracle_reference: Option<&Box3>,
    ) -> crate::Result<StepOutput> {
        let near = frame.crop(&self.last, 2.0);
        if !near.points.is_empty() {
            let n = near.points.len() as f64;
            let cx = near.points.iter().map(|p| f64::from(p[0])).sum::<f64>() / n;
            let cy = near.points.iter().map(|p| f64::from(p[1])).sum::<f64>() / n;
            self.last.x = cx;
            self.last.y = cy;
        }
        let score = near.points.len() as f32;
        Ok(StepOutput {
            pred: self.last,
            score,
            candidates: vec![self.last],
            scores: vec![score],
        })
    }
}
