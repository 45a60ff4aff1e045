//! The service's work on a session's targets: building them from the frame they join on, a
//! multi-target frame's changes (drops, adds), and the checks around them.

use std::sync::Arc;

use crate::geometry::PointCloud;

use super::super::backend::SessionStart;
use super::super::error::ServiceError;
use super::super::session::{Session, SessionSlot};
use super::super::target::{Target, TargetReply, TargetResult};
use super::super::target_input::{TargetInput, TargetSettings, in_target};
use super::{FrameInput, Service, fnv1a};

impl Service {
    /// Refuses `adding` more targets to a session of `holding` when that passes the limit.
    pub(super) fn check_target_room(
        &self,
        holding: usize,
        adding: usize,
    ) -> Result<(), ServiceError> {
        let max = self.settings.max_targets_per_session;
        if holding + adding > max {
            return Err(ServiceError::InvalidArgument(format!(
                "a session may follow at most {max} targets (--max-targets-per-session); it holds {holding} and {adding} more were asked for"
            )));
        }
        Ok(())
    }

    /// Builds targets from the frame they join on, in parallel on blocking threads (each
    /// crops the frame and builds its model): one result per input, in order.
    pub(super) async fn start_targets(
        &self,
        base_seed: u64,
        defaults: &TargetSettings,
        multi_target: bool,
        inputs: Vec<TargetInput>,
        points: &Arc<PointCloud>,
    ) -> Vec<Result<Target, ServiceError>> {
        let server = self.settings.tracker_options();
        let starts = inputs.into_iter().map(|t| {
            let settings = t.settings.over(defaults);
            let seed = match (multi_target, t.settings.seed) {
                (_, Some(seed)) => seed,
                (false, None) => base_seed,
                // Each target draws its own numbers, reproducibly.
                (true, None) => fnv1a(&format!("{base_seed}/{}", t.id)),
            };
            let backend = self.backend.clone();
            let points = points.clone();
            let id = t.id.clone();
            let permit = self.targets.reserve();
            async move {
                let permit = permit.map_err(|e| in_target(&id, e))?;
                let options = settings
                    .tracker_options(server)
                    .map_err(|e| in_target(&id, e))?;
                let start = SessionStart {
                    init_box: t.init_box,
                    points,
                    seed,
                    options,
                    class: settings.class,
                    reacquire: settings.reacquire,
                };
                let state = tokio::task::spawn_blocking(move || backend.start_session(&start))
                    .await
                    .map_err(|e| ServiceError::Internal(format!("target start failed: {e}")))?
                    .map_err(|e| in_target(&id, e))?;
                Ok(Target {
                    id: id.into(),
                    class: settings.class,
                    seed,
                    top_k: settings.top_k.unwrap_or(0),
                    reacquire: settings.reacquire,
                    state,
                    last: TargetResult::joined(t.init_box),
                    permit,
                })
            }
        });
        futures_util::future::join_all(starts).await
    }

    /// A multi-target frame's changes to its session, before its targets step: the targets
    /// it drops leave the slot (kept aside in case the frame is refused), and the ones it
    /// adds are built on its points. Returns (joined, leaving, refused changes' answers).
    pub(super) async fn change_targets(
        &self,
        session: &Arc<Session>,
        slot: &mut SessionSlot,
        drop_targets: &[String],
        add_targets: Vec<TargetInput>,
        frame: &Arc<PointCloud>,
    ) -> (Vec<Target>, Vec<(usize, Target)>, Vec<TargetReply>) {
        let mut refused = Vec::new();
        let mut leaving = Vec::new();
        for id in drop_targets {
            match slot.targets.iter().position(|t| *t.id == **id) {
                Some(at) => leaving.push((at, slot.targets.remove(at))),
                None => refused.push(TargetReply {
                    id: id.as_str().into(),
                    joined: false,
                    result: Err(ServiceError::NotFound(format!(
                        "frame.drop_targets: session {:?} has no target {id:?}",
                        session.id
                    ))),
                }),
            }
        }
        let mut adds = Vec::new();
        for t in add_targets {
            let taken = slot.targets.iter().any(|held| *held.id == *t.id)
                || adds.iter().any(|a: &TargetInput| a.id == t.id);
            let problem = if taken {
                Some(ServiceError::AlreadyExists(format!(
                    "frame.add_targets: session {:?} already follows a target {:?}; pick another id, or drop it first",
                    session.id, t.id
                )))
            } else {
                self.check_target_room(slot.targets.len() + adds.len(), 1)
                    .err()
            };
            match problem {
                Some(e) => refused.push(TargetReply {
                    id: t.id.as_str().into(),
                    joined: false,
                    result: Err(e),
                }),
                None => adds.push(t),
            }
        }
        if adds.is_empty() {
            return (Vec::new(), leaving, refused);
        }
        let ids: Vec<String> = adds.iter().map(|t| t.id.clone()).collect();
        let started = self
            .start_targets(session.seed, &session.defaults, true, adds, frame)
            .await;
        let mut joined = Vec::new();
        for (id, target) in ids.into_iter().zip(started) {
            match target {
                Ok(t) => joined.push(t),
                Err(e) => refused.push(TargetReply {
                    id: id.into(),
                    joined: false,
                    result: Err(e),
                }),
            }
        }
        (joined, leaving, refused)
    }
}

/// A frame's target changes fit its session's kind.
pub(super) fn check_frame_changes(
    session: &Session,
    input: &FrameInput,
) -> Result<(), ServiceError> {
    let changes = !(input.add_targets.is_empty()
        && input.drop_targets.is_empty()
        && input.target_oracles.is_empty());
    if !session.multi_target && changes {
        return Err(ServiceError::InvalidArgument(format!(
            "frame.add_targets, drop_targets, hold_targets and target_oracles are for multi-target sessions, and session {:?} follows one object; start a session with `targets` (or `multi_target`) to follow several",
            session.id
        )));
    }
    if session.multi_target && input.oracle.is_some() {
        return Err(ServiceError::InvalidArgument(
            "frame.oracle_box is a single-target session's; give a multi-target session's per target, in frame.target_oracles".to_string(),
        ));
    }
    Ok(())
}

/// Puts targets a refused frame would have dropped back where they were.
pub(super) fn restore_leaving(targets: &mut Vec<Target>, mut leaving: Vec<(usize, Target)>) {
    // Removed front to back, each at its index then: reinserted back to front.
    while let Some((at, t)) = leaving.pop() {
        targets.insert(at.min(targets.len()), t);
    }
}
