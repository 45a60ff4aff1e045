//! Sessions: per-session tracker state and the registry that holds them (mini-redis's `Db`
//! pattern: a map behind a short-held lock, with a background task evicting idle entries).
//!
//! A session's state sits behind an async mutex. A frame takes the lock before it is queued and
//! the queued job owns the guard until the worker has applied the frame, so at most one frame
//! per session is in flight, frames apply in arrival order, and a client that goes away mid-frame
//! cannot leave the state half-updated.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use tokio::sync::{OwnedMutexGuard, oneshot};

use crate::geometry::{Box3, PointCloud};
use crate::kitti::ObjectClass;
use crate::tracker::{ReacquireMode, TrackState};

use super::auth::Tenant;
use super::backend::{SessionState, StepResult};
use super::error::ServiceError;
use super::thumbnail::LastView;

/// Where one frame's time went.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timing {
    pub queue: Duration,
    pub inference: Duration,
    pub total: Duration,
}

/// The answer to one frame (or, with seq 0, to the start).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackReply {
    pub session_id: Arc<str>,
    pub seq: u64,
    pub timestamp_us: i64,
    pub pred: Box3,
    pub score: f32,
    /// The best candidates, best first (at most the frame's top_k), each with its index in
    /// proposal order.
    pub candidates: Vec<(Box3, f32, u32)>,
    /// How many candidates the tracker scored.
    pub num_candidates: u32,
    pub timing: Timing,
    pub batch_size: u32,
    /// The calibrated probability that `pred` is on the target; None on seq 0 and without a
    /// calibration for the session's class and settings.
    pub confidence: Option<f32>,
    /// The track's state after this frame.
    pub state: TrackState,
}

/// The part of a session only the frame holding the lock touches.
pub struct SessionSlot {
    pub state: SessionState,
    pub last_seq: u64,
    /// Replayed when a client resends `last_seq`.
    pub last_reply: TrackReply,
}

/// What `GetSession` reports; readable while a frame is in flight.
#[derive(Debug, Clone)]
pub struct Summary {
    pub last_seq: u64,
    pub last_box: Box3,
    pub last_score: f32,
    pub last_confidence: Option<f32>,
    pub state: TrackState,
    pub frames: u64,
    pub last_active: Instant,
    /// When the first frame after the start was answered (the frame rate's origin).
    pub first_frame_at: Option<Instant>,
    /// What the live page's thumbnail shows of the last frame.
    pub last_view: Arc<LastView>,
}

impl Summary {
    /// Frames per second since the first frame; 0 before the second.
    pub fn frame_rate_hz(&self) -> f64 {
        let Some(first) = self.first_frame_at else {
            return 0.0;
        };
        let span = self
            .last_active
            .saturating_duration_since(first)
            .as_secs_f64();
        if self.frames < 2 || span <= 0.0 {
            return 0.0;
        }
        (self.frames - 1) as f64 / span
    }
}

/// Who a session belongs to and how it was started: what its snapshot carries besides the
/// track and the last frame.
#[derive(Debug, Clone)]
pub struct SessionMeta {
    pub id: Arc<str>,
    pub owner: Tenant,
    pub class: Option<ObjectClass>,
    pub seed: u64,
    pub top_k: u32,
    /// The session's own re-acquisition mode, when it chose one.
    pub reacquire: Option<ReacquireMode>,
    /// Under which generation of the state store's record this server holds the session (0
    /// without a store; a takeover's is one more than the previous owner's).
    pub generation: u64,
}

pub struct Session {
    pub id: Arc<str>,
    /// Who created it: only this tenant can see, feed or close it.
    pub owner: Tenant,
    pub class: Option<ObjectClass>,
    pub seed: u64,
    pub top_k: u32,
    pub reacquire: Option<ReacquireMode>,
    pub generation: u64,
    slot: Arc<tokio::sync::Mutex<SessionSlot>>,
    summary: Mutex<Summary>,
    closed: AtomicBool,
    /// Its step panicked: the state may be half-updated and is never stepped again.
    failed: AtomicBool,
    /// Frames admitted and not yet answered (see [`Session::reserve_frame`]).
    pending: AtomicUsize,
    /// The generation another server took the session over under, once a write found it (0:
    /// not moved).
    moved_to: AtomicU64,
    /// Held by the session's snapshot write in flight: the next write, and the next answer,
    /// wait for it (tokio's mutex is fair, so writes land in frame order).
    write_lane: Arc<tokio::sync::Mutex<()>>,
}

/// A frame's place in its session's line, from admission to its answer.
pub struct PendingFrame(Arc<Session>);

impl Drop for PendingFrame {
    fn drop(&mut self) {
        self.0.pending.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A summary's fields are written together under the lock, so a poisoned lock still holds a
/// consistent value.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Session {
    /// A session whose last applied frame is `last_seq` (0 for a new one) with answer `reply`.
    pub fn new(
        meta: SessionMeta,
        state: SessionState,
        last_seq: u64,
        reply: TrackReply,
    ) -> Session {
        let summary = Summary {
            last_seq,
            last_box: reply.pred,
            last_score: reply.score,
            last_confidence: reply.confidence,
            state: reply.state,
            frames: last_seq,
            last_active: Instant::now(),
            first_frame_at: None,
            last_view: Arc::new(LastView::boxed(&reply.pred)),
        };
        Session {
            id: meta.id,
            owner: meta.owner,
            class: meta.class,
            seed: meta.seed,
            top_k: meta.top_k,
            reacquire: meta.reacquire,
            generation: meta.generation,
            slot: Arc::new(tokio::sync::Mutex::new(SessionSlot {
                state,
                last_seq,
                last_reply: reply,
            })),
            summary: Mutex::new(summary),
            closed: AtomicBool::new(false),
            failed: AtomicBool::new(false),
            pending: AtomicUsize::new(0),
            moved_to: AtomicU64::new(0),
            write_lane: Arc::new(tokio::sync::Mutex::new(())),
        }
    }

    /// Waits for the session's snapshot write in flight, and holds the lane for the next.
    pub async fn lock_write_lane(&self) -> OwnedMutexGuard<()> {
        self.write_lane.clone().lock_owned().await
    }

    /// Another server holds the session now, under `generation`.
    pub fn mark_moved(&self, generation: u64) {
        self.moved_to.store(generation.max(1), Ordering::Release);
    }

    /// The generation another server took the session over under, if one did.
    pub fn moved_to(&self) -> Option<u64> {
        Some(self.moved_to.load(Ordering::Acquire)).filter(|&g| g > 0)
    }

    pub fn summary(&self) -> Summary {
        lock(&self.summary).clone()
    }

    pub fn touch(&self) {
        lock(&self.summary).last_active = Instant::now();
    }

    pub fn is_closed(&self) -> bool {
        self.closed.load(Ordering::Acquire)
    }

    fn mark_closed(&self) {
        self.closed.store(true, Ordering::Release);
    }

    pub fn has_failed(&self) -> bool {
        self.failed.load(Ordering::Acquire)
    }

    fn mark_failed(&self) {
        self.failed.store(true, Ordering::Release);
        self.mark_closed();
    }

    /// Admits one more frame unless `max` are already waiting or in flight: frames of one
    /// session apply one at a time, so a client that sends faster than that only piles up
    /// decoded frames (a frame per millisecond on one session).
    pub fn reserve_frame(self: &Arc<Self>, max: usize) -> Option<PendingFrame> {
        self.pending
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < max).then_some(n + 1)
            })
            .ok()
            .map(|_| PendingFrame(self.clone()))
    }

    /// Waits for the session's previous frame to finish and takes its state.
    pub async fn lock_slot(&self) -> OwnedMutexGuard<SessionSlot> {
        self.slot.clone().lock_owned().await
    }

    fn is_busy(&self) -> bool {
        self.slot.try_lock().is_err()
    }

    /// The reply of the last applied frame, for a resumed stream.
    pub async fn last_reply(&self) -> TrackReply {
        self.slot.lock().await.last_reply.clone()
    }
}

/// One frame on its way through the queue, the batcher and a worker.
pub struct Job {
    pub session: Arc<Session>,
    pub slot: OwnedMutexGuard<SessionSlot>,
    pub frame: PointCloud,
    pub oracle: Option<Box3>,
    pub seq: u64,
    pub timestamp_us: i64,
    pub top_k: u32,
    pub received: Instant,
    pub enqueued: Instant,
    pub deadline: Instant,
    /// Hand the slot back with the answer instead of releasing it: the service writes the
    /// session's snapshot to the state store before the next frame may step it.
    pub keep_slot: bool,
    pub reply: oneshot::Sender<Result<Applied, ServiceError>>,
}

/// An applied frame's answer, and the session's slot when the job was told to keep it.
pub struct Applied {
    pub reply: TrackReply,
    pub slot: Option<OwnedMutexGuard<SessionSlot>>,
}

/// The best `k` candidates, best first, with their proposal-order indices.
pub fn top_candidates(all: Vec<(Box3, f32)>, k: usize) -> Vec<(Box3, f32, u32)> {
    if k == 0 {
        return Vec::new();
    }
    let mut all: Vec<(Box3, f32, u32)> = all
        .into_iter()
        .enumerate()
        .map(|(i, (b, s))| (b, s, i as u32))
        .collect();
    all.sort_by(|a, b| b.1.total_cmp(&a.1));
    all.truncate(k);
    all
}

impl Job {
    /// Applies a worker's result to the session and answers the waiting request. The state
    /// is updated even if the client has gone: the lock guard is released only here.
    /// Returns the track's state change, if the frame changed it.
    pub fn complete(
        mut self,
        result: Result<StepResult, ServiceError>,
        queue: Duration,
        inference: Duration,
        batch_size: usize,
    ) -> Option<(TrackState, TrackState)> {
        if matches!(result, Err(ServiceError::SessionFailed(_))) {
            // Marked before the slot is released, so no later frame steps the state.
            self.session.mark_failed();
        }
        let before = self.slot.last_reply.state;
        let answer = result.map(|step| {
            let reply = TrackReply {
                session_id: self.session.id.clone(),
                seq: self.seq,
                timestamp_us: self.timestamp_us,
                pred: step.pred,
                score: step.score,
                num_candidates: step.candidates.len() as u32,
                candidates: top_candidates(step.candidates, self.top_k as usize),
                timing: Timing {
                    queue,
                    inference,
                    total: self.received.elapsed(),
                },
                batch_size: batch_size as u32,
                confidence: step.confidence.map(|c| c as f32),
                state: step.state,
            };
            self.slot.last_seq = self.seq;
            self.slot.last_reply = reply.clone();
            // Captured before the summary lock: a readers' lock is never held over a frame.
            let view = Arc::new(LastView::capture(
                &self.frame,
                &reply.pred,
                &reply.candidates,
            ));
            let mut s = lock(&self.session.summary);
            s.last_seq = self.seq;
            s.last_box = reply.pred;
            s.last_score = reply.score;
            s.last_confidence = reply.confidence;
            s.state = reply.state;
            s.frames += 1;
            let now = Instant::now();
            s.last_active = now;
            s.first_frame_at.get_or_insert(now);
            s.last_view = view;
            reply
        });
        let change = answer
            .as_ref()
            .ok()
            .map(|r| (before, r.state))
            .filter(|(a, b)| a != b);
        let slot = self.keep_slot.then_some(self.slot);
        let _ = self.reply.send(answer.map(|reply| Applied { reply, slot }));
        change
    }

    /// Answers without stepping (stale frame, shutdown); the state is unchanged.
    pub fn reject(self, error: ServiceError) {
        let _ = self.reply.send(Err(error));
    }
}

pub struct Registry {
    sessions: Mutex<HashMap<Arc<str>, Arc<Session>>>,
    max_sessions: usize,
}

impl Registry {
    pub fn new(max_sessions: usize) -> Registry {
        Registry {
            sessions: Mutex::new(HashMap::new()),
            max_sessions,
        }
    }

    pub fn len(&self) -> usize {
        lock(&self.sessions).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn contains(&self, id: &str) -> bool {
        lock(&self.sessions).contains_key(id)
    }

    pub fn is_full(&self) -> bool {
        self.len() >= self.max_sessions
    }

    pub fn max_sessions(&self) -> usize {
        self.max_sessions
    }

    pub fn insert(&self, session: Arc<Session>) -> Result<(), ServiceError> {
        self.insert_within(session, usize::MAX, || capacity_error(usize::MAX))
    }

    /// [`Registry::insert`], also refusing with `owner_full()` when the session's owner holds
    /// `owner_limit` sessions already: counted under the same lock as the capacity, so
    /// concurrent creates cannot overshoot.
    pub fn insert_within(
        &self,
        session: Arc<Session>,
        owner_limit: usize,
        owner_full: impl FnOnce() -> ServiceError,
    ) -> Result<(), ServiceError> {
        let mut map = lock(&self.sessions);
        if map.contains_key(&session.id) {
            return Err(already_exists(&session.id));
        }
        if map.len() >= self.max_sessions {
            return Err(capacity_error(self.max_sessions));
        }
        if owner_limit < self.max_sessions
            && map.values().filter(|s| s.owner == session.owner).count() >= owner_limit
        {
            return Err(owner_full());
        }
        map.insert(session.id.clone(), session);
        Ok(())
    }

    /// How many sessions `owner` holds.
    pub fn count_owned(&self, owner: &Tenant) -> usize {
        lock(&self.sessions)
            .values()
            .filter(|s| s.owner == *owner)
            .count()
    }

    pub fn get(&self, id: &str) -> Result<Arc<Session>, ServiceError> {
        lock(&self.sessions)
            .get(id)
            .cloned()
            .ok_or_else(|| not_found(id))
    }

    pub fn remove(&self, id: &str) -> Result<Arc<Session>, ServiceError> {
        let session = lock(&self.sessions)
            .remove(id)
            .ok_or_else(|| not_found(id))?;
        session.mark_closed();
        Ok(session)
    }

    /// Removes exactly `session`: not another one created under its id since it was looked up.
    pub fn remove_exact(&self, session: &Arc<Session>) -> Result<(), ServiceError> {
        let mut map = lock(&self.sessions);
        match map.get(&session.id) {
            Some(s) if Arc::ptr_eq(s, session) => {
                map.remove(&session.id);
                session.mark_closed();
                Ok(())
            }
            _ => Err(not_found(&session.id)),
        }
    }

    /// Sessions sorted by id.
    pub fn list(&self) -> Vec<Arc<Session>> {
        let mut all: Vec<_> = lock(&self.sessions).values().cloned().collect();
        all.sort_by(|a, b| a.id.cmp(&b.id));
        all
    }

    /// Removes sessions idle for longer than `timeout`. A session with a frame in flight is
    /// busy, not idle (Triton counts idleness from the moment no request is queued).
    pub fn evict_idle(&self, timeout: Duration, now: Instant) -> Vec<Arc<Session>> {
        let mut map = lock(&self.sessions);
        let idle: Vec<Arc<str>> = map
            .values()
            .filter(|s| now.saturating_duration_since(s.summary().last_active) > timeout)
            .filter(|s| !s.is_busy())
            .map(|s| s.id.clone())
            .collect();
        idle.iter()
            .filter_map(|id| map.remove(id))
            .inspect(|s| s.mark_closed())
            .collect()
    }

    /// Removes the sessions whose step panicked (their clients may never send again).
    pub fn remove_failed(&self) -> Vec<Arc<Session>> {
        let mut map = lock(&self.sessions);
        let failed: Vec<Arc<str>> = map
            .values()
            .filter(|s| s.has_failed())
            .map(|s| s.id.clone())
            .collect();
        failed.iter().filter_map(|id| map.remove(id)).collect()
    }

    pub fn remove_all(&self) -> Vec<Arc<Session>> {
        let mut map = lock(&self.sessions);
        map.drain()
            .map(|(_, s)| {
                s.mark_closed();
                s
            })
            .collect()
    }
}

pub fn not_found(id: &str) -> ServiceError {
    ServiceError::NotFound(format!(
        "no session {id:?} on this server (never created, closed, or evicted after idling)"
    ))
}

fn already_exists(id: &str) -> ServiceError {
    ServiceError::AlreadyExists(format!(
        "session {id:?} already exists; pick another id or resume it"
    ))
}

pub fn capacity_error(max: usize) -> ServiceError {
    ServiceError::overloaded(format!(
        "the server holds its maximum of {max} sessions; close one or retry later"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reply(id: &str) -> TrackReply {
        TrackReply {
            session_id: id.into(),
            seq: 0,
            timestamp_us: 0,
            pred: Box3::new([0.0; 3], [1.0; 3], 0.0),
            score: 1.0,
            candidates: Vec::new(),
            num_candidates: 0,
            timing: Timing::default(),
            batch_size: 0,
            confidence: None,
            state: TrackState::Tracking,
        }
    }

    fn session(id: &str) -> Arc<Session> {
        owned(id, Tenant::anonymous())
    }

    fn owned(id: &str, owner: Tenant) -> Arc<Session> {
        let state = crate::server::backend::test_state();
        let meta = SessionMeta {
            id: id.into(),
            owner,
            class: None,
            seed: 1,
            top_k: 0,
            reacquire: None,
            generation: 0,
        };
        Arc::new(Session::new(meta, state, 0, reply(id)))
    }

    #[test]
    fn registry_enforces_capacity_and_unique_ids() {
        let r = Registry::new(2);
        r.insert(session("a")).unwrap();
        assert!(matches!(
            r.insert(session("a")),
            Err(ServiceError::AlreadyExists(_))
        ));
        r.insert(session("b")).unwrap();
        assert!(matches!(
            r.insert(session("c")),
            Err(ServiceError::Overloaded { .. })
        ));
        let a = r.remove("a").unwrap();
        assert!(a.is_closed());
        assert!(matches!(r.get("a"), Err(ServiceError::NotFound(_))));
        r.insert(session("c")).unwrap();
        let ids: Vec<_> = r.list().iter().map(|s| s.id.to_string()).collect();
        assert_eq!(ids, ["b", "c"]);
    }

    #[test]
    fn an_owner_limit_counts_only_that_owners_sessions() {
        let r = Registry::new(8);
        let full = || ServiceError::InvalidArgument("owner full".into());
        let internal = Tenant::internal();
        r.insert_within(owned("a1", Tenant::anonymous()), 2, full)
            .unwrap();
        r.insert_within(owned("a2", Tenant::anonymous()), 2, full)
            .unwrap();
        assert_eq!(
            r.insert_within(owned("a3", Tenant::anonymous()), 2, full),
            Err(full())
        );
        r.insert_within(owned("i1", internal.clone()), 2, full)
            .unwrap();
        assert_eq!(r.count_owned(&Tenant::anonymous()), 2);
        assert_eq!(r.count_owned(&internal), 1);
        // remove_exact leaves a newer session of the same id alone.
        let old = r.get("a1").unwrap();
        r.remove("a1").unwrap();
        r.insert(owned("a1", internal)).unwrap();
        assert!(matches!(
            r.remove_exact(&old),
            Err(ServiceError::NotFound(_))
        ));
        let new = r.get("a1").unwrap();
        r.remove_exact(&new).unwrap();
        assert!(new.is_closed() && !r.contains("a1"));
    }

    #[tokio::test]
    async fn idle_eviction_skips_busy_sessions() {
        let r = Registry::new(4);
        r.insert(session("idle")).unwrap();
        r.insert(session("busy")).unwrap();
        let busy = r.get("busy").unwrap();
        let _guard = busy.lock_slot().await;
        let later = Instant::now() + Duration::from_secs(10);
        let evicted = r.evict_idle(Duration::from_secs(1), later);
        assert_eq!(evicted.len(), 1);
        assert_eq!(&*evicted[0].id, "idle");
        assert!(r.contains("busy"));
        assert!(
            r.evict_idle(Duration::from_secs(1), Instant::now())
                .is_empty()
        );
    }

    #[test]
    fn top_candidates_are_best_first() {
        let b = Box3::new([0.0; 3], [1.0; 3], 0.0);
        let all = vec![(b, 0.1), (b, 0.9), (b, f32::NAN), (b, 0.5)];
        let top: Vec<f32> = top_candidates(all, 2).iter().map(|c| c.1).collect();
        assert_eq!(top[1], 0.9);
        assert!(top_candidates(vec![(b, 1.0)], 0).is_empty());
    }
}
