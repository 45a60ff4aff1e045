//! TEMPORARY stand-in for the tracker API (common.md "Tracker API") until the tracker branch is
//! merged into main; removed at that merge. Keeps the position of the reference box.
#![allow(dead_code)]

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
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
pub enum Aggregation {
    Previous,
    First,
    FirstAndPrevious,
    All,
}

#[derive(Debug, Clone, Default)]
pub struct TrackerConfig {
    pub placeholder: u8,
}

pub struct TrackerOptions {
    pub search: SearchKind,
    pub candidates: usize,
    pub aggregation: Aggregation,
}

pub struct SingleObjectTracker {
    last: Box3,
    model: PointCloud,
}

impl SingleObjectTracker {
    pub fn new(_config: &TrackerConfig, _options: &TrackerOptions) -> crate::Result<Self> {
        Ok(SingleObjectTracker {
            last: Box3::new([0.0; 3], [1.0; 3], 0.0),
            model: PointCloud::new(Vec::new()),
        })
    }
    pub fn start(&mut self, first_box: &Box3, _first_frame: &PointCloud, _seed: u64) {
        self.last = *first_box;
    }
    pub fn step(
        &mut self,
        _frame: &PointCloud,
        oracle: Option<&Box3>,
    ) -> crate::Result<StepOutput> {
        let pred = *oracle.unwrap_or(&self.last);
        self.last = pred;
        Ok(StepOutput {
            pred,
            score: 0.0,
            candidates: vec![pred],
            scores: vec![0.0],
        })
    }
    pub fn last_box(&self) -> &Box3 {
        &self.last
    }
    pub fn model(&self) -> &PointCloud {
        &self.model
    }
}
