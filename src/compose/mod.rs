//! The composition layer: builds a tracker from its options and a model set.
//!
//! It sits above the tracker core ([`crate::tracker`]: traits, the step, the classical parts) and
//! the learned backend ([`crate::learned`]: the ONNX Runtime graphs), so neither has to know the
//! other: this is the one place that decides which parts are learned, opens the model set when
//! [`TrackerOptions::needs_models`] says so, and wires RPN proposals and the Siamese scorer into a
//! [`SingleObjectTracker`]. The evaluator, the benchmarks and the service all build through it.

mod lost;

use std::path::Path;

use crate::config::{Config, cli_name};
use crate::error::{Error, Result};
use crate::kitti::ObjectClass;
use crate::learned::{ModelBundle, ModelSets, RpnProposals, SharedTimings, SiameseScorer, models};
use crate::tracker::{
    CandidateScorer, ProposalGenerator, SingleObjectTracker, TrackerConfig, TrackerOptions,
    classical_generator, classical_scorer, models_missing, validate_settings,
};

pub use lost::{SessionLost, calibrate_command, calibration_path, graph_hashes, lost_plan};

/// The model sets `options` need (one per class, [`ModelSets`]), opened and verified from
/// `dir`; None when they need none. `intra_threads` is each ONNX Runtime session's intra-op
/// thread count.
pub fn open_models(
    options: &TrackerOptions,
    dir: &Path,
    config: &Config,
    intra_threads: usize,
) -> Result<Option<ModelSets>> {
    if !options.needs_models() {
        return Ok(None);
    }
    let mut learned = Vec::new();
    if options.search.is_learned() {
        learned.push(format!("--search {}", cli_name(&options.search)));
    }
    if options.scorer.is_learned() {
        learned.push(format!("--scorer {}", cli_name(&options.scorer)));
    }
    let verb = if learned.len() > 1 { "need" } else { "needs" };
    ModelSets::open(dir, config, intra_threads)
        .map(Some)
        .map_err(|e| {
            Error::InvalidArgument(format!(
                "{} {verb} the model directory {} (--models DIR, or BEVTRACK_MODELS): {e}",
                learned.join(" and "),
                dir.display()
            ))
        })
}

/// The cores this process may use (1 when the platform cannot tell): what the intra-op threads,
/// the service's workers and the experiment's latency step are sized by.
pub fn available_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Intra-op threads for each tracker's ONNX Runtime sessions when `trackers` run side by side:
/// the machine's cores shared out, at least one.
pub fn intra_threads(trackers: usize) -> usize {
    (available_cores() / trackers.max(1)).max(1)
}

/// The tracker `options` ask for; `models` supplies the learned generator and scorer (each
/// tracker opens its own ONNX Runtime sessions from the verified bytes).
pub fn build_tracker(
    config: &TrackerConfig,
    options: &TrackerOptions,
    models: Option<&ModelBundle>,
) -> Result<SingleObjectTracker> {
    build_tracker_timed(config, options, models, None)
}

/// The tracker `options` ask for, for an object of `class`: its learned parts run on the
/// class's own model set, or the default set where the class has none ([`ModelSets::for_class`]).
pub fn build_class_tracker(
    config: &TrackerConfig,
    options: &TrackerOptions,
    models: Option<&ModelSets>,
    class: ObjectClass,
) -> Result<SingleObjectTracker> {
    build_tracker(config, options, models.map(|m| &**m.for_class(Some(class))))
}

/// [`build_tracker`] whose learned parts add their stage times to `timings`.
pub fn build_tracker_timed(
    config: &TrackerConfig,
    options: &TrackerOptions,
    models: Option<&ModelBundle>,
    timings: Option<SharedTimings>,
) -> Result<SingleObjectTracker> {
    validate_settings(config, options)?;
    let learned = |part: &str| models.ok_or_else(|| models_missing(part));
    let proposals: Box<dyn ProposalGenerator> = match classical_generator(config, options.search) {
        Some(classical) => classical,
        None => Box::new(rpn_proposals(learned("search rpn")?, timings.clone())?),
    };
    let scorer: Box<dyn CandidateScorer> = match classical_scorer(config, options.scorer) {
        Some(classical) => classical,
        None => Box::new(siamese_scorer(learned("scorer siamese")?, timings)?),
    };
    Ok(SingleObjectTracker::with_parts(
        config, options, proposals, scorer,
    ))
}

/// The BEV RPN generator on its own ONNX Runtime sessions of `models`.
pub fn rpn_proposals(models: &ModelBundle, timings: Option<SharedTimings>) -> Result<RpnProposals> {
    rpn_proposals_with_threads(models, timings, models.intra_threads)
}

/// [`rpn_proposals`] on sessions of `intra_threads` rather than the bundle's.
pub fn rpn_proposals_with_threads(
    models: &ModelBundle,
    timings: Option<SharedTimings>,
    intra_threads: usize,
) -> Result<RpnProposals> {
    Ok(RpnProposals::new(
        models.session_with_threads(models::TEMPLATE, intra_threads)?,
        models.session_with_threads(models::SEARCH, intra_threads)?,
        &models.config,
        timings,
    ))
}

/// The 3D Siamese scorer on its own ONNX Runtime session of `models`.
pub fn siamese_scorer(
    models: &ModelBundle,
    timings: Option<SharedTimings>,
) -> Result<SiameseScorer> {
    siamese_scorer_with_threads(models, timings, models.intra_threads)
}

/// [`siamese_scorer`] on a session of `intra_threads` rather than the bundle's.
pub fn siamese_scorer_with_threads(
    models: &ModelBundle,
    timings: Option<SharedTimings>,
    intra_threads: usize,
) -> Result<SiameseScorer> {
    Ok(SiameseScorer::new(
        models.session_with_threads(models::POINTNET, intra_threads)?,
        models.shape_points,
        timings,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracker::{Aggregation, ScorerKind, SearchKind};

    fn options(search: SearchKind, scorer: ScorerKind) -> TrackerOptions {
        TrackerOptions {
            search,
            candidates: 16,
            aggregation: Aggregation::All,
            scorer,
        }
    }

    #[test]
    fn classical_options_open_no_models_and_learned_ones_name_their_flags() {
        let config = Config::load(None).expect("the embedded configuration");
        let missing = Path::new("/nonexistent/bevtrack-models");
        let classical = options(SearchKind::Kalman, ScorerKind::Chamfer);
        assert!(
            open_models(&classical, missing, &config, 1)
                .expect("classical options never read the directory")
                .is_none()
        );
        let rpn = options(SearchKind::Rpn, ScorerKind::Chamfer);
        let e = open_models(&rpn, missing, &config, 1)
            .expect_err("a missing model directory")
            .to_string();
        assert!(e.contains("--search rpn needs the model directory"), "{e}");
        assert!(!e.contains("--scorer"), "{e}");
        let both = options(SearchKind::Rpn, ScorerKind::Siamese);
        let e = open_models(&both, missing, &config, 1)
            .expect_err("a missing model directory")
            .to_string();
        assert!(e.contains("--search rpn and --scorer siamese need"), "{e}");
    }

    #[test]
    fn a_learned_part_without_models_is_refused_by_name() {
        let config = Config::load(None).expect("the embedded configuration");
        let e = build_tracker(
            &config.tracker,
            &options(SearchKind::Kalman, ScorerKind::Siamese),
            None,
        )
        .err()
        .expect("no model set for the Siamese scorer")
        .to_string();
        assert!(e.contains("scorer siamese needs the learned models"), "{e}");
        assert!(
            build_tracker(
                &config.tracker,
                &options(SearchKind::Kalman, ScorerKind::Chamfer),
                None
            )
            .is_ok()
        );
    }
}
