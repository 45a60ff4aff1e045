//! What a request says about a session's targets, checked: each target's settings (unset ones
//! take the session's, then the server's) and a target as it joins. Shared by the gRPC and REST
//! decoders and the service.

use crate::geometry::Box3;
use crate::kitti::ObjectClass;
use crate::tracker::{Aggregation, ReacquireMode, ScorerKind, SearchKind, TrackerOptions};

use super::error::ServiceError;
use super::input::MAX_SESSION_CANDIDATES;

/// The most candidates a session may give the learned scorer: the PointNet embeds every
/// candidate, about 0.35 ms each on one core, so 1,024 already take a worker for a third of a
/// second per frame.
pub const MAX_SIAMESE_CANDIDATES: usize = 1024;

/// A target's settings as a request gives them: unset ones take the session's, then the
/// server's.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TargetSettings {
    pub class: Option<ObjectClass>,
    pub seed: Option<u64>,
    pub top_k: Option<u32>,
    pub search: Option<SearchKind>,
    pub candidates: Option<usize>,
    pub aggregation: Option<Aggregation>,
    pub scorer: Option<ScorerKind>,
    /// The target's own re-acquisition mode; None takes the server's.
    pub reacquire: Option<ReacquireMode>,
}

impl TargetSettings {
    /// These settings, with `defaults`' where these leave one unset.
    pub fn over(&self, defaults: &TargetSettings) -> TargetSettings {
        TargetSettings {
            class: self.class.or(defaults.class),
            seed: self.seed.or(defaults.seed),
            top_k: self.top_k.or(defaults.top_k),
            search: self.search.or(defaults.search),
            candidates: self.candidates.or(defaults.candidates),
            aggregation: self.aggregation.or(defaults.aggregation),
            scorer: self.scorer.or(defaults.scorer),
            reacquire: self.reacquire.or(defaults.reacquire),
        }
    }

    /// The target's own tracker settings: the server's with these overrides, or None (the
    /// backend's) when these override nothing; refused when the candidates are more than the
    /// chosen scorer takes.
    pub fn tracker_options(
        &self,
        server: TrackerOptions,
    ) -> Result<Option<TrackerOptions>, ServiceError> {
        let overridden = self.search.is_some()
            || self.candidates.is_some()
            || self.aggregation.is_some()
            || self.scorer.is_some();
        let options = overridden.then(|| TrackerOptions {
            search: self.search.unwrap_or(server.search),
            candidates: self.candidates.unwrap_or(server.candidates),
            aggregation: self.aggregation.unwrap_or(server.aggregation),
            scorer: self.scorer.unwrap_or(server.scorer),
        });
        if let Some(o) = &options {
            check_session_candidates(o)?;
        }
        Ok(options)
    }
}

/// One target of a start or an added target: its id, its box in the frame it joins on, and
/// its own settings.
#[derive(Debug, Clone)]
pub struct TargetInput {
    /// Client-chosen, unique in its session; empty for a single-target session's one target.
    pub id: String,
    pub init_box: Box3,
    pub settings: TargetSettings,
}

/// A start's targets must have distinct ids.
pub fn check_unique_targets(targets: &[TargetInput]) -> Result<(), ServiceError> {
    for (i, t) in targets.iter().enumerate() {
        if targets[..i].iter().any(|u| u.id == t.id) {
            return Err(ServiceError::InvalidArgument(format!(
                "start.targets[{i}].target_id {:?} is given twice; target ids are unique in a session",
                t.id
            )));
        }
    }
    Ok(())
}

/// `e` as the error of target `id` (unchanged for a single-target session's unnamed one).
pub fn in_target(id: &str, e: ServiceError) -> ServiceError {
    if id.is_empty() {
        e
    } else {
        e.map_message(|m| format!("target {id:?}: {m}"))
    }
}

/// The per-scorer bound on a session's candidates.
pub fn check_session_candidates(o: &TrackerOptions) -> Result<(), ServiceError> {
    let max = match o.scorer {
        ScorerKind::Siamese => MAX_SIAMESE_CANDIDATES,
        ScorerKind::Chamfer => MAX_SESSION_CANDIDATES as usize,
    };
    if o.candidates > max {
        return Err(ServiceError::InvalidArgument(format!(
            "start.candidates = {} is more than the {} scorer takes per frame (at most {max})",
            o.candidates,
            format!("{:?}", o.scorer).to_lowercase()
        )));
    }
    Ok(())
}
