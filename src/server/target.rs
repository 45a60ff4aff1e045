//! The objects a session follows, and one frame's work on them.
//!
//! A session holds one or more targets (a single-target session is a session with one target,
//! answered in the single-target form). A frame is decoded once; each live target becomes one
//! job that owns the target for its step and shares the frame, so a session's targets step in
//! parallel on the workers. The frame's gather (a task of its own, so a client that goes away
//! cannot strand a target on the way) puts every target back in its session's slot, in join
//! order, before the slot is released: each target still sees its frames strictly in order.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{OwnedMutexGuard, oneshot};

use crate::geometry::{Box3, PointCloud};
use crate::kitti::ObjectClass;
use crate::tracker::{ReacquireMode, TrackState};

use super::backend::{SessionState, StepResult};
use super::error::ServiceError;
use super::metrics::Metrics;
use super::session::{ReplyBody, Session, SessionSlot, Timing, TrackReply, top_candidates};

/// How many targets the server's sessions hold, against `--max-targets`: each target holds a
/// [`TargetPermit`] from here, returned when the target is dropped (whichever way its session
/// or the target itself goes), so the count needs no bookkeeping on the removal paths.
#[derive(Debug)]
pub struct TargetPool {
    held: Arc<AtomicUsize>,
    max: usize,
}

impl TargetPool {
    pub fn new(max: usize) -> TargetPool {
        TargetPool {
            held: Arc::new(AtomicUsize::new(0)),
            max,
        }
    }

    /// Targets held now.
    pub fn held(&self) -> usize {
        self.held.load(Ordering::Acquire)
    }

    /// A permit for one more target, unless the server holds its maximum.
    pub fn reserve(&self) -> Result<TargetPermit, ServiceError> {
        self.held
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < self.max).then_some(n + 1)
            })
            .map(|_| TargetPermit(self.held.clone()))
            .map_err(|_| {
                ServiceError::overloaded(format!(
                    "the server holds its maximum of {} targets over all sessions (--max-targets); close a session or drop a target, or retry later",
                    self.max
                ))
            })
    }
}

/// One target's place in its server's [`TargetPool`].
#[derive(Debug)]
pub struct TargetPermit(Arc<AtomicUsize>);

impl Drop for TargetPermit {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// One object of a session: its settings, its track, and its last result.
pub struct Target {
    /// Client-chosen; empty in a single-target session.
    pub id: Arc<str>,
    pub class: Option<ObjectClass>,
    pub seed: u64,
    pub top_k: u32,
    /// The target's own re-acquisition mode, when it chose one.
    pub reacquire: Option<ReacquireMode>,
    pub state: SessionState,
    pub last: TargetResult,
    pub permit: TargetPermit,
}

/// A target's answer to one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetResult {
    pub pred: Box3,
    pub score: f32,
    /// The best candidates, best first (at most the frame's top_k), each with its index in
    /// proposal order.
    pub candidates: Vec<(Box3, f32, u32)>,
    /// How many candidates the tracker scored.
    pub num_candidates: u32,
    pub timing: Timing,
    pub batch_size: u32,
    /// The calibrated probability that `pred` is on the target; None on its first frame and
    /// without a calibration for its class and settings.
    pub confidence: Option<f32>,
    pub state: TrackState,
}

impl TargetResult {
    /// A target's result on the frame it joins: the box it was given.
    pub fn joined(init_box: Box3) -> TargetResult {
        TargetResult {
            pred: init_box,
            score: 1.0,
            candidates: Vec::new(),
            num_candidates: 0,
            timing: Timing::default(),
            batch_size: 0,
            confidence: None,
            state: TrackState::Tracking,
        }
    }
}

/// One target's line in a multi-target session's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetReply {
    pub id: Arc<str>,
    /// It joined on this frame: its box is the one it was added with.
    pub joined: bool,
    /// Its result, or why it has none on this frame (a target whose step failed is dropped
    /// from the session; any other error leaves it as it was, to step on the next frame).
    pub result: Result<TargetResult, ServiceError>,
}

/// What a session's summary shows of one target.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetSummary {
    pub id: Arc<str>,
    pub class: Option<ObjectClass>,
    pub last: TargetResult,
}

impl Target {
    /// Its line in the answer to the frame it joined on.
    pub fn joined_reply(&self) -> TargetReply {
        TargetReply {
            id: self.id.clone(),
            joined: true,
            result: Ok(self.last.clone()),
        }
    }

    pub fn summary(&self) -> TargetSummary {
        TargetSummary {
            id: self.id.clone(),
            class: self.class,
            last: self.last.clone(),
        }
    }
}

/// One target's step of one frame, on its way through the queue, the batcher and a worker.
pub struct Job {
    pub session: Arc<Session>,
    /// The target's place in the frame: a batch never holds one target twice.
    pub index: u32,
    /// Lent to the job for the step and handed back with its answer.
    pub target: Target,
    pub frame: Arc<PointCloud>,
    pub oracle: Option<Box3>,
    pub enqueued: Instant,
    pub deadline: Instant,
    pub reply: oneshot::Sender<Stepped>,
}

/// A job's answer: the target back, and its step's result.
pub struct Stepped {
    pub target: Target,
    pub result: Result<StepResult, ServiceError>,
    pub queue: Duration,
    pub inference: Duration,
    pub batch_size: usize,
}

impl Job {
    /// Which target of which session this job steps.
    pub fn key(&self) -> (Arc<str>, u32) {
        (self.session.id.clone(), self.index)
    }

    /// Hands the target back with the worker's result.
    pub fn complete(
        self,
        result: Result<StepResult, ServiceError>,
        queue: Duration,
        inference: Duration,
        batch_size: usize,
    ) {
        let _ = self.reply.send(Stepped {
            target: self.target,
            result,
            queue,
            inference,
            batch_size,
        });
    }

    /// Hands the target back unstepped (stale frame, shutdown).
    pub fn reject(self, error: ServiceError) {
        self.complete(Err(error), Duration::ZERO, Duration::ZERO, 0);
    }
}

/// A target's part in a frame: its job, or the target itself when it joined on this frame or
/// sits the frame out.
pub enum Pending {
    /// The target's id, and where its job answers.
    Queued(Arc<str>, oneshot::Receiver<Stepped>),
    Joined(Box<Target>),
    Held(Box<Target>),
}

/// What a frame's gather needs besides the jobs.
pub struct FrameContext {
    pub session: Arc<Session>,
    pub seq: u64,
    pub timestamp_us: i64,
    pub top_k: Option<u32>,
    pub received: Instant,
    pub frame: Arc<PointCloud>,
    pub metrics: Arc<Metrics>,
    /// Answers of targets refused before the step (a bad add, an unknown drop), in request
    /// order, after the stepped ones.
    pub refused: Vec<TargetReply>,
}

/// A target as the frame's gather got it back.
enum Returned {
    Stepped(Stepped),
    Joined(Target),
    Held(Target),
    /// Its job never came back (its worker went): its state is gone with it.
    Lost(Arc<str>),
}

/// Waits for every target of a frame, puts them back in `slot` and applies the frame's
/// answer. Runs as its own task: the targets return to the slot even if the request is gone.
pub async fn gather(
    cx: FrameContext,
    mut slot: OwnedMutexGuard<SessionSlot>,
    pending: Vec<Pending>,
) -> (
    OwnedMutexGuard<SessionSlot>,
    Result<TrackReply, ServiceError>,
) {
    let session = cx.session.clone();
    let mut returned = Vec::with_capacity(pending.len());
    for p in pending {
        returned.push(match p {
            Pending::Queued(id, rx) => rx
                .await
                .map_or_else(|_| Returned::Lost(id), Returned::Stepped),
            Pending::Joined(target) => Returned::Joined(*target),
            Pending::Held(target) => Returned::Held(*target),
        });
    }
    let answer = if session.multi_target {
        Ok(apply_multi(&cx, &mut slot, returned))
    } else {
        apply_single(&cx, &mut slot, returned)
    };
    if let Ok(reply) = &answer {
        slot.last_seq = cx.seq;
        slot.last_reply = reply.clone();
        session.record_frame(&slot, &cx.frame);
    }
    (slot, answer)
}

/// A single-target frame: its target's error is the frame's, and the seq stays.
fn apply_single(
    cx: &FrameContext,
    slot: &mut SessionSlot,
    returned: Vec<Returned>,
) -> Result<TrackReply, ServiceError> {
    let Some(Returned::Stepped(s)) = returned.into_iter().next() else {
        cx.session.mark_failed();
        return Err(ServiceError::Internal(
            "the worker dropped the frame".to_string(),
        ));
    };
    let Stepped {
        mut target,
        result,
        queue,
        inference,
        batch_size,
    } = s;
    match result {
        Ok(step) => {
            let result = target_result(cx, &target, step, queue, inference, batch_size);
            record_transition(cx, target.last.state, result.state);
            target.last = result.clone();
            slot.targets.push(target);
            Ok(TrackReply {
                session_id: cx.session.id.clone(),
                seq: cx.seq,
                timestamp_us: cx.timestamp_us,
                timing: result.timing,
                batch_size: result.batch_size,
                body: ReplyBody::Single(result),
            })
        }
        Err(e) => {
            if matches!(e, ServiceError::SessionFailed(_)) {
                // Marked before the slot is released, so no later frame steps the state.
                cx.session.mark_failed();
            } else {
                slot.targets.push(target);
            }
            Err(e)
        }
    }
}

/// A multi-target frame: every target answers for itself, and the frame applies. A target
/// whose step failed (panicked) or whose job never came back leaves the session.
fn apply_multi(cx: &FrameContext, slot: &mut SessionSlot, returned: Vec<Returned>) -> TrackReply {
    let mut replies = Vec::with_capacity(returned.len() + cx.refused.len());
    let (mut queue, mut inference, mut batch) = (Duration::ZERO, Duration::ZERO, 0);
    for r in returned {
        let (target, reply) = match r {
            Returned::Lost(id) => {
                replies.push(TargetReply {
                    result: Err(ServiceError::TargetFailed(format!(
                        "target {id:?} left the session: the worker stepping it stopped; add it again"
                    ))),
                    id,
                    joined: false,
                });
                continue;
            }
            Returned::Held(target) => {
                slot.targets.push(target);
                continue;
            }
            Returned::Joined(target) => {
                let reply = target.joined_reply();
                (target, reply)
            }
            Returned::Stepped(Stepped {
                mut target,
                result,
                queue: q,
                inference: i,
                batch_size,
            }) => {
                let result = result
                    .map_err(|e| target_failed(&target.id, e))
                    .map(|step| {
                        queue = queue.max(q);
                        inference += i;
                        batch = batch.max(batch_size as u32);
                        let result = target_result(cx, &target, step, q, i, batch_size);
                        record_transition(cx, target.last.state, result.state);
                        target.last = result.clone();
                        result
                    });
                let reply = TargetReply {
                    id: target.id.clone(),
                    joined: false,
                    result,
                };
                (target, reply)
            }
        };
        if !matches!(reply.result, Err(ServiceError::TargetFailed(_))) {
            slot.targets.push(target);
        }
        replies.push(reply);
    }
    replies.extend(cx.refused.iter().cloned());
    TrackReply {
        session_id: cx.session.id.clone(),
        seq: cx.seq,
        timestamp_us: cx.timestamp_us,
        timing: Timing {
            queue,
            inference,
            total: cx.received.elapsed(),
        },
        batch_size: batch,
        body: ReplyBody::Multi(replies),
    }
}

/// A panicked step fails its target, not the session: the target leaves, the others go on.
fn target_failed(id: &str, e: ServiceError) -> ServiceError {
    match e {
        ServiceError::SessionFailed(_) => ServiceError::TargetFailed(format!(
            "target {id:?} left the session after an internal error (its step panicked); add it again"
        )),
        other => other,
    }
}

fn target_result(
    cx: &FrameContext,
    target: &Target,
    step: StepResult,
    queue: Duration,
    inference: Duration,
    batch_size: usize,
) -> TargetResult {
    let top_k = cx.top_k.unwrap_or(target.top_k);
    TargetResult {
        pred: step.pred,
        score: step.score,
        num_candidates: step.candidates.len() as u32,
        candidates: top_candidates(step.candidates, top_k as usize),
        timing: Timing {
            queue,
            inference,
            total: cx.received.elapsed(),
        },
        batch_size: batch_size as u32,
        confidence: step.confidence.map(|c| c as f32),
        state: step.state,
    }
}

fn record_transition(cx: &FrameContext, from: TrackState, to: TrackState) {
    if from != to {
        cx.metrics.transitions.record(from, to);
    }
}

/// A single-target session's target for the unit tests of the serving machinery.
#[cfg(test)]
pub(crate) fn test_target() -> Target {
    Target {
        id: "".into(),
        class: None,
        seed: 1,
        top_k: 0,
        reacquire: None,
        state: super::backend::test_state(),
        last: TargetResult::joined(Box3::new([0.0; 3], [1.0; 3], 0.0)),
        permit: TargetPool::new(1)
            .reserve()
            .expect("an empty pool has room"),
    }
}
