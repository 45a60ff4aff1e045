//! The BEV Siamese RPN as a proposal generator: the frame rasterised around the reference box,
//! the model point cloud rasterised, template graph → correlation kernels, search graph →
//! anchor probabilities and offsets, then the top C anchors by windowed score, decoded.

use std::time::Instant;

use super::anchors::ProposalRanker;
use super::config::LearnedConfig;
use super::timings::{SharedTimings, Stage, record};
use crate::bev::{model_bev, search_bev};
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};
use crate::infer::{OnnxModel, Tensor};
use crate::tracker::{ProposalContext, ProposalGenerator, Proposals};

/// The RPN proposal generator; owns its two sessions.
pub struct RpnProposals {
    template: OnnxModel,
    search: OnnxModel,
    config: LearnedConfig,
    ranker: ProposalRanker,
    /// The kernels of the last model cloud, keyed by its fingerprint.
    kernels: Option<(u64, Tensor, Tensor)>,
    /// The anchor probabilities of the last proposals.
    timings: Option<SharedTimings>,
}

/// A fingerprint of the model cloud: its length and an FNV-1a hash of every coordinate's bits.
/// All points, not a few: under aggregation `all` a full model changes by reservoir
/// replacements that keep its length and may spare any chosen subset, and a stale kernel is a
/// silent tracking error. Hashing 8192 points takes tens of microseconds against milliseconds
/// for the template graph, which only the `first` policy (and steps that leave the model
/// unchanged) let us skip.
fn model_fingerprint(model: &PointCloud) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ model.points.len() as u64;
    for p in &model.points {
        for v in &p[..3] {
            h = (h ^ u64::from(v.to_bits())).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

impl RpnProposals {
    pub fn new(
        template: OnnxModel,
        search: OnnxModel,
        config: &LearnedConfig,
        timings: Option<SharedTimings>,
    ) -> RpnProposals {
        RpnProposals {
            template,
            search,
            ranker: ProposalRanker::new(&config.rpn, &config.bev),
            config: config.clone(),
            kernels: None,
            timings,
        }
    }

    fn kernels(&mut self, model: &PointCloud) -> Result<(Tensor, Tensor)> {
        let key = model_fingerprint(model);
        if let Some((k, cls, reg)) = &self.kernels
            && *k == key
        {
            return Ok((cls.clone(), reg.clone()));
        }
        let t = Instant::now();
        let bev = &self.config.bev;
        let m = bev.model_size_px as i64;
        let raster = Tensor::new(vec![1, bev.channels() as i64, m, m], model_bev(model, bev))?;
        record(&self.timings, Stage::Bev, t);
        let t = Instant::now();
        let mut out = self.template.run(&[raster])?.into_iter();
        record(&self.timings, Stage::Rpn, t);
        let (Some(cls), Some(reg)) = (out.next(), out.next()) else {
            return Err(Error::Inference(format!(
                "{}: fewer than two outputs",
                self.template.path().display()
            )));
        };
        self.kernels = Some((key, cls.clone(), reg.clone()));
        Ok((cls, reg))
    }

    /// The (cls_prob, reg) of one frame (batch item 0, row-major).
    pub fn score_map(
        &mut self,
        frame: &PointCloud,
        reference: &Box3,
        model: &PointCloud,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let t = Instant::now();
        let bev = &self.config.bev;
        let s = bev.search_size_px as i64;
        let raster = Tensor::new(
            vec![1, bev.channels() as i64, s, s],
            search_bev(frame, reference, bev),
        )?;
        record(&self.timings, Stage::Bev, t);
        let (cls_kernel, reg_kernel) = self.kernels(model)?;
        let t = Instant::now();
        let mut out = self
            .search
            .run(&[raster, cls_kernel, reg_kernel])?
            .into_iter();
        record(&self.timings, Stage::Rpn, t);
        let (Some(cls), Some(reg)) = (out.next(), out.next()) else {
            return Err(Error::Inference(format!(
                "{}: fewer than two outputs",
                self.search.path().display()
            )));
        };
        let a = self.ranker.anchors.len();
        if cls.data.len() != a || reg.data.len() != 2 * a {
            return Err(Error::Inference(format!(
                "{}: {} probabilities and {} offsets for {a} anchors",
                self.search.path().display(),
                cls.data.len(),
                reg.data.len()
            )));
        }
        Ok((cls.data, reg.data))
    }

    pub fn ranker(&self) -> &ProposalRanker {
        &self.ranker
    }
}

impl ProposalGenerator for RpnProposals {
    fn name(&self) -> &str {
        "rpn"
    }

    fn reset(&mut self, _first: &Box3) {
        self.kernels = None;
    }

    fn reach_m(&self) -> Option<f64> {
        Some(self.ranker.reach_m())
    }

    fn propose(&mut self, ctx: &ProposalContext<'_>) -> Result<Proposals> {
        let (cls, reg) = self.score_map(ctx.frame, ctx.reference, ctx.model)?;
        let t = Instant::now();
        let r = ctx.reference;
        let proposals = Proposals::scored(
            self.ranker
                .top(&cls, &reg, ctx.count, r.l, r.w)
                .into_iter()
                .map(|(a, [x, y, yaw])| (r.offset(x, y, 0.0, yaw), cls[a])),
        );
        record(&self.timings, Stage::Postprocess, t);
        Ok(proposals)
    }
}
