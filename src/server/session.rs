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

use tokio::sync::OwnedMutexGuard;

use crate::geometry::{Box3, PointCloud};
use crate::kitti::ObjectClass;
use crate::tracker::{ReacquireMode, TrackState};

use super::auth::Tenant;
use super::error::ServiceError;
use super::target::{Target, TargetReply, TargetResult, TargetSummary};
use super::target_input::TargetSettings;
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
    /// The frame's: a single target's own, or, over a multi-target frame, the longest queue
    /// wait and the targets' summed step time.
    pub timing: Timing,
    /// The largest batch a target of the frame was stepped in.
    pub batch_size: u32,
    pub body: ReplyBody,
}

/// A single-target session's one result, or a multi-target session's line per target.
#[derive(Debug, Clone, PartialEq)]
pub enum ReplyBody {
    Single(TargetResult),
    /// In join order: the targets stepped, then the ones this frame added, then refused
    /// changes.
    Multi(Vec<TargetReply>),
}

impl TrackReply {
    /// The answer to a session's start.
    pub fn started(session_id: Arc<str>, body: ReplyBody) -> TrackReply {
        TrackReply {
            session_id,
            seq: 0,
            timestamp_us: 0,
            timing: Timing::default(),
            batch_size: 0,
            body,
        }
    }

    /// The single-target result; None in a multi-target answer.
    pub fn single(&self) -> Option<&TargetResult> {
        match &self.body {
            ReplyBody::Single(r) => Some(r),
            ReplyBody::Multi(_) => None,
        }
    }
}

/// The part of a session only the frame holding the lock touches.
pub struct SessionSlot {
    /// In join order; a single-target session's one target has the empty id.
    pub targets: Vec<Target>,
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
    /// Every target's last result, in join order (shared: a summary is cloned by every reader,
    /// idle eviction's included).
    pub targets: Arc<[TargetSummary]>,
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
    /// Started with a list of targets: answered per target, and targets may join and leave.
    pub multi_target: bool,
    /// The settings a multi-target session's targets take unless they set their own.
    pub defaults: TargetSettings,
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
    pub multi_target: bool,
    pub defaults: TargetSettings,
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
        targets: Vec<Target>,
        last_seq: u64,
        reply: TrackReply,
    ) -> Session {
        let first = targets.first().map(|t| &t.last);
        let empty = TargetResult::joined(Box3::new([0.0; 3], [0.0; 3], 0.0));
        let shown = first.unwrap_or(&empty);
        let summary = Summary {
            last_seq,
            last_box: shown.pred,
            last_score: shown.score,
            last_confidence: shown.confidence,
            state: shown.state,
            frames: last_seq,
            last_active: Instant::now(),
            first_frame_at: None,
            last_view: Arc::new(LastView::boxed(
                &targets.iter().map(|t| t.last.pred).collect::<Vec<_>>(),
            )),
            targets: targets
                .iter()
                .map(Target::summary)
                .collect::<Vec<_>>()
                .into(),
        };
        Session {
            id: meta.id,
            owner: meta.owner,
            class: meta.class,
            seed: meta.seed,
            top_k: meta.top_k,
            reacquire: meta.reacquire,
            generation: meta.generation,
            multi_target: meta.multi_target,
            defaults: meta.defaults,
            slot: Arc::new(tokio::sync::Mutex::new(SessionSlot {
                targets,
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

    /// An applied frame's mark on the summary (the slot holds it already). The thumbnail is
    /// captured before the summary lock: a readers' lock is never held over a frame's points.
    pub fn record_frame(&self, slot: &SessionSlot, frame: &PointCloud) {
        let first = slot.targets.first().map(|t| &t.last);
        // Every target's box in one picture; a session of one target also shows its candidates.
        let preds: Vec<Box3> = slot.targets.iter().map(|t| t.last.pred).collect();
        let view = first.map(|r| Arc::new(LastView::capture(frame, &preds, &r.candidates)));
        let targets: Arc<[TargetSummary]> = slot
            .targets
            .iter()
            .map(Target::summary)
            .collect::<Vec<_>>()
            .into();
        let mut s = lock(&self.summary);
        s.last_seq = slot.last_seq;
        if let Some(r) = first {
            s.last_box = r.pred;
            s.last_score = r.score;
            s.last_confidence = r.confidence;
            s.state = r.state;
        }
        if let Some(view) = view {
            s.last_view = view;
        }
        s.targets = targets;
        s.frames += 1;
        let now = Instant::now();
        s.last_active = now;
        s.first_frame_at.get_or_insert(now);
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

    pub(crate) fn mark_failed(&self) {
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

/// A single-target session for the unit tests of the serving machinery, which never step it.
#[cfg(test)]
pub(crate) fn test_session(id: &str, owner: Tenant) -> Arc<Session> {
    let target = super::target::test_target();
    let reply = TrackReply::started(id.into(), ReplyBody::Single(target.last.clone()));
    let meta = SessionMeta {
        id: id.into(),
        owner,
        class: None,
        seed: 1,
        top_k: 0,
        reacquire: None,
        generation: 0,
        multi_target: false,
        defaults: TargetSettings::default(),
    };
    Arc::new(Session::new(meta, vec![target], 0, reply))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(id: &str) -> Arc<Session> {
        test_session(id, Tenant::anonymous())
    }

    fn owned(id: &str, owner: Tenant) -> Arc<Session> {
        test_session(id, owner)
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
