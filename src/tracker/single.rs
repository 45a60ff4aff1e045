//! The tracking step: previous box + model + frame → candidates → scores → new box + model.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::confidence::Evidence;
use super::reacquire::{Widened, widened_choice};
use super::watch::{LostSetup, LostWatch};
use super::{
    CandidateScorer, ChamferScorer, ExhaustiveGrid, GeneratorState, KalmanSampler, ModelAggregator,
    ParticleFilter, ProposalContext, ProposalGenerator, Proposals, ScorerKind, SearchKind,
    SearchRegion, StepOutput, TrackState, TrackerConfig, TrackerOptions, TrackerState,
    crop_canonical, resample_points,
};
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};

/// Parts a caller lends to one [`SingleObjectTracker::step_with`]; `None` uses the tracker's own.
#[derive(Default)]
pub struct Parts<'a> {
    pub proposals: Option<&'a mut dyn ProposalGenerator>,
    pub scorer: Option<&'a mut dyn CandidateScorer>,
}

/// One tracklet at a time: `start` with the first ground-truth box, then `step` per frame.
///
/// Each step crops every candidate at `crop_scale` in its own frame, resamples it (and the model)
/// to the scorer's point count, scores, and moves to the best candidate (the first on ties),
/// keeping the reference box's size. z is never searched: it stays the reference's (SC3D).
/// The model then takes the new box's crop by the aggregation policy, and the generator gets
/// `observe`. A step that fails (no candidates, a non-finite box or score) changes nothing the
/// tracker owns: the next step continues from the last good box, model and RNG state.
///
/// The track itself is a [`TrackerState`]; this type owns the parts that step it.
pub struct SingleObjectTracker {
    config: TrackerConfig,
    options: TrackerOptions,
    proposals: Box<dyn ProposalGenerator>,
    scorer: Box<dyn CandidateScorer>,
    /// Confidence, state and re-acquisition; None leaves every step as the paper's.
    setup: Option<LostSetup>,
    track: Option<TrackerState>,
}

/// What [`SingleObjectTracker::last_box`] and `model` show before the first `start`.
const NO_BOX: Box3 = Box3 {
    x: 0.0,
    y: 0.0,
    z: 0.0,
    l: 0.0,
    w: 0.0,
    h: 0.0,
    yaw: 0.0,
};
static NO_POINTS: PointCloud = PointCloud { points: Vec::new() };

/// The chosen candidate: the highest `scores[i] + weight × prior[i]`, the first on ties; an absent
/// prior counts as zero. The prior holds one value per candidate ([`Proposals`](super::Proposals) guarantees it).
fn select(scores: &[f32], prior: Option<&[f32]>, weight: f64) -> usize {
    let prior = prior.filter(|_| weight > 0.0);
    let fused = |i: usize| f64::from(scores[i]) + prior.map_or(0.0, |p| weight * f64::from(p[i]));
    let mut best = 0;
    for i in 1..scores.len() {
        if fused(i) > fused(best) {
            best = i;
        }
    }
    best
}

/// What one frame's search looks at.
struct Search<'a> {
    watch: Option<(&'a LostWatch, &'a LostSetup)>,
    frame: &'a PointCloud,
    reference: &'a Box3,
    model: &'a PointCloud,
    count: usize,
    crop_scale: f64,
}

impl Search<'_> {
    /// The frame's candidates: the usual search around the reference, or the widened search
    /// of a LOST track when `watch` says so — then also how many of them are the usual
    /// search's (at the front) and the predicted box.
    fn propose(
        &self,
        proposals: &mut dyn ProposalGenerator,
    ) -> Result<(Proposals, Option<(usize, Box3)>)> {
        let widened = self
            .watch
            .and_then(|(w, setup)| w.widened(setup).map(|m| (m, w, setup)));
        let Some((mode, watch, setup)) = widened else {
            let usual = proposals.propose(&ProposalContext {
                reference: self.reference,
                frame: self.frame,
                model: self.model,
                count: self.count,
            })?;
            return Ok((usual, None));
        };
        let predicted = watch.predicted(setup).unwrap_or(*self.reference);
        let (proposals, usual) = Widened {
            mode,
            config: &setup.config,
            last: self.reference,
            predicted: &predicted,
            frame: self.frame,
            model: self.model,
            count: self.count,
            crop_scale: self.crop_scale,
        }
        .propose(proposals)?;
        Ok((proposals, Some((usual, predicted))))
    }
}

/// Refuses an empty or non-finite candidate set, naming the generator.
fn check_candidates(generator: &str, candidates: &[Box3]) -> Result<()> {
    if candidates.is_empty() {
        return Err(Error::Tracker(format!(
            "generator {generator} proposed no candidates"
        )));
    }
    if let Some(i) = candidates.iter().position(|c| !c.is_finite()) {
        return Err(Error::Tracker(format!(
            "generator {generator} proposed a non-finite candidate {i}: {:?}",
            candidates[i]
        )));
    }
    Ok(())
}

/// Refuses scores that do not match the candidates one to one or are not finite.
fn check_scores(scorer: &str, scores: &[f32], candidates: usize) -> Result<()> {
    if scores.len() != candidates {
        return Err(Error::Tracker(format!(
            "scorer {scorer} returned {} scores for {candidates} candidates",
            scores.len()
        )));
    }
    if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
        return Err(Error::Tracker(format!(
            "scorer {scorer} gave candidate {i} of {candidates} the non-finite score {}",
            scores[i]
        )));
    }
    Ok(())
}

/// Independent sub-seeds from one tracklet seed (SplitMix64 finaliser of seed + stream).
fn derive_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed.wrapping_add(stream.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The settings every tracker must satisfy, whoever builds its parts.
pub fn validate_settings(config: &TrackerConfig, options: &TrackerOptions) -> Result<()> {
    config.validate()?;
    if options.candidates == 0 {
        return Err(Error::InvalidArgument(
            "tracker candidates must be at least 1".to_string(),
        ));
    }
    Ok(())
}

/// The error of a learned `part` asked for without a model set.
pub fn models_missing(part: &str) -> Error {
    Error::InvalidArgument(format!(
        "{part} needs the learned models: give a model directory (--models DIR, or BEVTRACK_MODELS)"
    ))
}

/// The classical generator of `kind`; None for a learned one.
pub fn classical_generator(
    config: &TrackerConfig,
    kind: SearchKind,
) -> Option<Box<dyn ProposalGenerator>> {
    match kind {
        SearchKind::Exhaustive => Some(Box::new(ExhaustiveGrid::new(config))),
        SearchKind::Kalman => Some(Box::new(KalmanSampler::new(config))),
        SearchKind::Particle => Some(Box::new(ParticleFilter::new(config))),
        SearchKind::Rpn => None,
    }
}

/// The classical scorer of `kind`; None for a learned one.
pub fn classical_scorer(
    config: &TrackerConfig,
    kind: ScorerKind,
) -> Option<Box<dyn CandidateScorer>> {
    match kind {
        ScorerKind::Chamfer => Some(Box::new(ChamferScorer::new(config))),
        ScorerKind::Siamese => None,
    }
}

impl SingleObjectTracker {
    /// The tracker with the classical generator and scorer `options` pick; the learned kinds
    /// (`rpn`, `siamese`) are built by the composition layer, which lends them through
    /// [`SingleObjectTracker::with_parts`].
    pub fn new(config: &TrackerConfig, options: &TrackerOptions) -> Result<Self> {
        validate_settings(config, options)?;
        let proposals = classical_generator(config, options.search)
            .ok_or_else(|| models_missing("search rpn"))?;
        let scorer = classical_scorer(config, options.scorer)
            .ok_or_else(|| models_missing("scorer siamese"))?;
        Ok(Self::with_parts(config, options, proposals, scorer))
    }

    /// The tracker with any generator and scorer (`options.search` is then informational).
    pub fn with_parts(
        config: &TrackerConfig,
        options: &TrackerOptions,
        proposals: Box<dyn ProposalGenerator>,
        scorer: Box<dyn CandidateScorer>,
    ) -> Self {
        SingleObjectTracker {
            config: config.clone(),
            options: *options,
            proposals,
            scorer,
            setup: None,
            track: None,
        }
    }

    /// New tracklet: first box is ground truth; seed makes candidate sampling and point
    /// resampling reproducible.
    pub fn start(&mut self, first_box: &Box3, first_frame: &PointCloud, seed: u64) {
        self.track = Some(TrackerState::start_with(
            &self.config,
            &self.options,
            self.setup.is_some(),
            first_box,
            first_frame,
            seed,
            Some(self.proposals.as_mut()),
        ));
    }

    /// One frame. `oracle_reference` = Some(current GT) centres the search on it (SC3D's
    /// idealised setting); None = previous result (realistic).
    pub fn step(
        &mut self,
        frame: &PointCloud,
        oracle_reference: Option<&Box3>,
    ) -> Result<StepOutput> {
        self.step_with(frame, oracle_reference, Parts::default())
    }

    /// [`SingleObjectTracker::step`] with parts lent by the caller in place of the tracker's
    /// own.
    pub fn step_with(
        &mut self,
        frame: &PointCloud,
        oracle_reference: Option<&Box3>,
        lent: Parts<'_>,
    ) -> Result<StepOutput> {
        let proposals: &mut dyn ProposalGenerator = match lent.proposals {
            Some(p) => p,
            None => self.proposals.as_mut(),
        };
        let scorer: &mut dyn CandidateScorer = match lent.scorer {
            Some(s) => s,
            None => self.scorer.as_mut(),
        };
        let track = self
            .track
            .as_mut()
            .ok_or_else(|| Error::Tracker("step called before start".to_string()))?;
        track.step(
            &self.config,
            self.setup.as_ref(),
            frame,
            oracle_reference,
            proposals,
            scorer,
        )
    }

    /// The generator and scorer, to rebuild a tracker around some of them.
    pub fn into_parts(self) -> (Box<dyn ProposalGenerator>, Box<dyn CandidateScorer>) {
        (self.proposals, self.scorer)
    }

    /// Judges every later step by `setup` (confidence, state, re-acquisition), from the next
    /// `start` on; None turns it off.
    pub fn set_lost_setup(&mut self, setup: Option<LostSetup>) {
        self.setup = setup;
    }

    /// The track's state after the last step (TRACKING without a lost setup).
    pub fn state(&self) -> TrackState {
        self.track
            .as_ref()
            .map_or(TrackState::Tracking, TrackerState::track_state)
    }

    /// The track as data, once started.
    pub fn track(&self) -> Option<&TrackerState> {
        self.track.as_ref()
    }

    pub fn last_box(&self) -> &Box3 {
        self.track.as_ref().map_or(&NO_BOX, |t| &t.last_box)
    }

    /// The accumulated model point cloud, in the object's canonical frame.
    pub fn model(&self) -> &PointCloud {
        self.track.as_ref().map_or(&NO_POINTS, TrackerState::model)
    }

    pub fn options(&self) -> &TrackerOptions {
        &self.options
    }
}

impl TrackerState {
    /// A new tracklet of `options` from its ground-truth box, judged (confidence and state) when
    /// `judged`. A classical generator's state is started here; a learned one keeps none.
    pub fn start(
        config: &TrackerConfig,
        options: &TrackerOptions,
        judged: bool,
        first_box: &Box3,
        first_frame: &PointCloud,
        seed: u64,
    ) -> TrackerState {
        let mut generator = classical_generator(config, options.search);
        Self::start_with(
            config,
            options,
            judged,
            first_box,
            first_frame,
            seed,
            generator
                .as_mut()
                .map(|g| g.as_mut() as &mut dyn ProposalGenerator),
        )
    }

    fn start_with(
        config: &TrackerConfig,
        options: &TrackerOptions,
        judged: bool,
        first_box: &Box3,
        first_frame: &PointCloud,
        seed: u64,
        proposals: Option<&mut dyn ProposalGenerator>,
    ) -> TrackerState {
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 1));
        let generator = proposals.map_or(GeneratorState::Stateless, |p| {
            p.reseed(derive_seed(seed, 2));
            p.reset(first_box);
            p.save()
        });
        let crop = crop_canonical(first_frame, first_box, config.crop_scale);
        let watch = judged.then(|| LostWatch::start(first_box, crop.len()));
        let mut model = ModelAggregator::new(options.aggregation, config.model_max_points);
        model.start(crop, &mut rng);
        TrackerState {
            options: *options,
            last_box: *first_box,
            rng,
            model,
            generator,
            watch,
        }
    }

    /// One frame of this track, with the generator and scorer a caller lends (a serving
    /// worker owns the ONNX Runtime sessions, whose `run` takes `&mut self`, and lends them to
    /// whichever session it steps). `setup` judges the step; it must be given exactly when the
    /// track was started judged. On an error the state is unchanged.
    pub fn step(
        &mut self,
        config: &TrackerConfig,
        setup: Option<&LostSetup>,
        frame: &PointCloud,
        oracle_reference: Option<&Box3>,
        proposals: &mut dyn ProposalGenerator,
        scorer: &mut dyn CandidateScorer,
    ) -> Result<StepOutput> {
        proposals.load(&self.generator)?;
        let reference = *oracle_reference.unwrap_or(&self.last_box);
        if !reference.is_finite() {
            return Err(Error::Tracker(format!(
                "reference box is not finite: {reference:?}"
            )));
        }
        let judge = self.watch.as_ref().zip(setup);
        let search = Search {
            watch: judge,
            frame,
            reference: &reference,
            model: self.model.model(),
            count: self.options.candidates,
            crop_scale: config.crop_scale,
        };
        let (proposed, widened) = search.propose(proposals)?;
        let (candidates, proposal_scores) = proposed.into_parts();
        check_candidates(proposals.name(), &candidates)?;

        // Work on a copy of the RNG, kept only if the frame succeeds.
        let mut rng = self.rng.clone();
        let scale = config.crop_scale;
        let n = scorer.shape_points().unwrap_or(config.shape_points);
        let region = SearchRegion::new(frame, &candidates, scale);
        let shapes: Vec<PointCloud> = candidates
            .iter()
            .map(|c| region.candidate_shape(c, scale, n, &mut rng))
            .collect();
        let model_shape = resample_points(self.model.model(), n, &mut rng);
        let scores = scorer.score(&model_shape, &shapes)?;
        check_scores(scorer.name(), &scores, candidates.len())?;

        let usual = widened.map_or(scores.len(), |(n, _)| n.min(scores.len()).max(1));
        let mut best = select(
            &scores[..usual],
            proposal_scores.as_deref().map(|p| &p[..usual]),
            config.proposal_score_weight,
        );
        if let (Some((_, predicted)), Some(setup)) = (widened, setup) {
            best = widened_choice(&scores, &candidates, usual, best, &predicted, &setup.config);
        }
        let widened = widened.is_some();
        let pred = Box3 {
            l: reference.l,
            w: reference.w,
            h: reference.h,
            ..candidates[best]
        };
        // The region covers every candidate as proposed; a generator that changed the size may
        // have proposed a smaller box than the prediction, so fall back to the whole frame.
        let crop = if pred == candidates[best] {
            region.crop_canonical(&pred, scale)
        } else {
            crop_canonical(frame, &pred, scale)
        };
        let mut watch = self.watch.clone();
        let verdict = watch.as_mut().zip(setup).map(|(w, setup)| {
            w.observe(
                setup,
                &Evidence {
                    scores: &scores,
                    candidates: &candidates,
                    proposal_scores: proposal_scores.as_deref(),
                    best,
                    usual: self.options.candidates,
                    previous: &self.last_box,
                    pred: &pred,
                    crop: &crop,
                },
            )
        });
        // While LOST the model is frozen: the crops of a drifting box would poison it.
        let frozen = watch.as_ref().zip(setup).is_some_and(|(w, s)| w.frozen(s));
        if !frozen {
            self.model.update(crop, &mut rng);
        }
        // A sampler refits on the usual search only; tiles around a guess would mislead it.
        if !widened {
            proposals.observe(&reference, &candidates, &scores);
        }
        self.generator = proposals.save();
        self.watch = watch;
        self.rng = rng;
        self.last_box = pred;
        tracing::trace!(
            best,
            score = scores[best],
            candidates = candidates.len(),
            region_points = region.len(),
            "tracker step"
        );
        Ok(StepOutput {
            pred,
            score: scores[best],
            candidates,
            scores,
            confidence: verdict.and_then(|v| v.confidence),
            state: verdict.map_or(TrackState::Tracking, |v| v.state),
            features: verdict.map(|v| v.features),
            widened,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::select;

    #[test]
    fn selection_adds_the_weighted_proposal_score() {
        let scores = [0.50, 0.48, 0.10];
        let rpn = [0.1, 0.9, 1.0];
        assert_eq!(select(&scores, None, 1.0), 0);
        assert_eq!(
            select(&scores, Some(&rpn), 0.0),
            0,
            "weight 0 is the paper's rule"
        );
        assert_eq!(
            select(&scores, Some(&rpn), 0.1),
            1,
            "0.48 + 0.09 > 0.50 + 0.01"
        );
        assert_eq!(select(&scores, Some(&rpn), 10.0), 2, "0.10 + 10 > 0.48 + 9");
        assert_eq!(
            select(&[0.2, 0.2], Some(&[0.5, 0.5]), 1.0),
            0,
            "first on ties"
        );
    }
}
