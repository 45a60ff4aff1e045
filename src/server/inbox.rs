//! What the batcher waits for: frames to step and workers that finished their batch, under one
//! lock and one condition variable. The batcher must wake on either (a frame of another tenant
//! can use a worker that a capped tenant may not; a finished worker lowers its tenant's count),
//! so it waits on both at once: no polling, and since every change is made under the lock and
//! then signalled, no wake-up is lost between the batcher's check and its wait.

use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::Instant;

use super::fair::FairQueue;
use super::target::Job;

pub struct InboxState {
    /// Frames not yet batched, in their tenants' turns; at most the inbox's capacity.
    pub waiting: FairQueue,
    /// Workers that finished a batch since the batcher last looked.
    pub finished: Vec<usize>,
    /// False once the engine stops taking frames.
    pub open: bool,
}

/// Why a frame was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    Full,
    Closed,
}

pub struct Inbox {
    state: Mutex<InboxState>,
    changed: Condvar,
    capacity: usize,
}

impl Inbox {
    pub fn new(capacity: usize) -> Inbox {
        Inbox {
            state: Mutex::new(InboxState {
                waiting: FairQueue::default(),
                finished: Vec::new(),
                open: true,
            }),
            changed: Condvar::new(),
            capacity: capacity.max(1),
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Queues a frame's jobs (one per target) unless the inbox is closed or full; never waits
    /// for room. A frame goes in whole: with room for one more, all of its jobs are queued
    /// (the inbox may then hold up to a session's targets more than its capacity). Refused
    /// jobs come back, so their targets return to their session.
    pub fn submit(&self, jobs: Vec<Job>) -> Result<(), (Refused, Vec<Job>)> {
        let mut state = self.lock();
        if !state.open {
            return Err((Refused::Closed, jobs));
        }
        if state.waiting.len() >= self.capacity {
            return Err((Refused::Full, jobs));
        }
        state.waiting.extend(jobs);
        drop(state);
        self.changed.notify_all();
        Ok(())
    }

    /// Worker `index` finished its batch.
    pub fn finished(&self, index: usize) {
        self.lock().finished.push(index);
        self.changed.notify_all();
    }

    /// No more frames; the batcher still serves those waiting.
    pub fn close(&self) {
        self.lock().open = false;
        self.changed.notify_all();
    }

    pub fn lock(&self) -> MutexGuard<'_, InboxState> {
        // The state stays consistent whatever panicked while holding it: each change is one
        // push or one assignment.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Releases the lock until something changes or `until` passes (None: no time limit).
    pub fn wait<'a>(
        &self,
        guard: MutexGuard<'a, InboxState>,
        until: Option<Instant>,
    ) -> MutexGuard<'a, InboxState> {
        match until {
            None => self
                .changed
                .wait(guard)
                .unwrap_or_else(PoisonError::into_inner),
            Some(t) => {
                let left = t.saturating_duration_since(Instant::now());
                self.changed
                    .wait_timeout(guard, left)
                    .unwrap_or_else(PoisonError::into_inner)
                    .0
            }
        }
    }
}
