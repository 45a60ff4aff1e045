//! The execution engine: a bounded queue, a dynamic batcher and N worker threads.
//!
//! Frames enter a bounded queue (a full queue is RESOURCE_EXHAUSTED at once, never a wait).
//! The batcher thread waits for an idle worker and a frame it may give it (`inbox.rs`: it
//! waits on both at once), then takes that frame and, up to `max_batch_size`, whatever else
//! arrives within `max_queue_delay` (Triton's dynamic batcher; with no delay it takes what is
//! already queued, as TEI does). Tenants take turns (`fair.rs`), and while several are active
//! none is given more than its share of the workers (`share.rs`). A batch never holds two
//! frames of one session (Triton's "oldest" sequence strategy): a later frame of a session
//! already in the batch waits for the next one. Frames past their deadline are answered
//! DEADLINE_EXCEEDED instead of stepped. Workers are plain threads, so the CPU-bound tracker
//! step never runs on the async runtime.

use std::collections::HashSet;
use std::panic::AssertUnwindSafe;
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::auth::Tenant;
use super::backend::{BackendWorker, BatchItem, StepResult, TrackerBackend, step_panicked};
use super::error::ServiceError;
use super::inbox::{Inbox, InboxState, Refused};
use super::metrics::Metrics;
use super::share::Shares;
use super::target::Job;

#[derive(Debug, Clone, Copy)]
pub struct EngineConfig {
    pub workers: usize,
    pub max_batch_size: usize,
    pub max_queue_delay: Duration,
    pub max_queue_size: usize,
}

/// What the batcher hands one worker.
struct Batch {
    jobs: Vec<Job>,
    /// No other frame is waiting or being stepped and no other tenant is active: the frame
    /// may use every core (a wide step beside another tenant's frame would take its core).
    alone: bool,
}

pub struct Engine {
    inbox: Arc<Inbox>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    metrics: Arc<Metrics>,
}

impl Engine {
    /// Creates the workers (failing if the backend cannot) and starts the threads.
    pub fn start(
        backend: &dyn TrackerBackend,
        config: EngineConfig,
        metrics: Arc<Metrics>,
    ) -> Result<Engine, ServiceError> {
        let workers = config.workers.max(1);
        let inbox = Arc::new(Inbox::new(config.max_queue_size));
        let mut batch_txs = Vec::with_capacity(workers);
        let mut threads = Vec::with_capacity(workers + 1);
        for index in 0..workers {
            let worker = backend.new_worker(index)?;
            let (batch_tx, batch_rx) = mpsc::channel::<Batch>();
            batch_txs.push(batch_tx);
            let inbox = inbox.clone();
            let metrics = metrics.clone();
            let handle = std::thread::Builder::new()
                .name(format!("bevtrack-worker-{index}"))
                .spawn(move || worker_loop(index, worker, batch_rx, &inbox, &metrics))
                .map_err(|e| ServiceError::Internal(format!("cannot start worker {index}: {e}")))?;
            threads.push(handle);
        }
        let batcher = Batcher {
            config,
            inbox: inbox.clone(),
            shares: Shares::new(workers),
            // Popped from the end: worker 0 first.
            free: (0..workers).rev().collect(),
            workers: batch_txs,
            metrics: metrics.clone(),
        };
        let handle = std::thread::Builder::new()
            .name("bevtrack-batcher".to_string())
            .spawn(move || batcher.run())
            .map_err(|e| ServiceError::Internal(format!("cannot start the batcher: {e}")))?;
        threads.push(handle);
        Ok(Engine {
            inbox,
            threads: Mutex::new(threads),
            metrics,
        })
    }

    /// Queues a frame's jobs, or says why they were refused and hands them back.
    pub fn submit(&self, jobs: Vec<Job>) -> Result<(), (ServiceError, Vec<Job>)> {
        let n = jobs.len() as i64;
        // Count before queueing: the batcher may take the jobs (and decrement) at once.
        self.metrics.queue_depth.add(n);
        let (refused, jobs) = match self.inbox.submit(jobs) {
            Ok(()) => return Ok(()),
            Err(r) => r,
        };
        self.metrics.queue_depth.sub(n);
        let error = match refused {
            Refused::Full => ServiceError::overloaded(format!(
                "the frame queue is full ({} frames); retry later",
                self.inbox.capacity()
            )),
            Refused::Closed => ServiceError::Unavailable("the server is shutting down".to_string()),
        };
        Err((error, jobs))
    }

    /// Stops taking frames; queued frames are still stepped. Then waits up to `timeout` for the
    /// batcher and workers to finish. Returns false if they did not finish in time.
    pub fn shutdown(&self, timeout: Duration) -> bool {
        self.inbox.close();
        let threads: Vec<_> = self
            .threads
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .drain(..)
            .collect();
        let deadline = Instant::now() + timeout;
        for t in threads {
            while !t.is_finished() {
                if Instant::now() >= deadline {
                    return false;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let _ = t.join();
        }
        true
    }
}

/// The batcher thread's state: which workers are idle and whose frames the others step.
struct Batcher {
    config: EngineConfig,
    inbox: Arc<Inbox>,
    shares: Shares,
    /// Idle workers.
    free: Vec<usize>,
    workers: Vec<Sender<Batch>>,
    metrics: Arc<Metrics>,
}

/// A batch the batcher formed for `worker`, before its stale frames are answered.
struct Formed {
    worker: usize,
    jobs: Vec<Job>,
    alone: bool,
    /// Tenants active when it formed (more than one: the workers were being shared).
    active: usize,
}

impl Batcher {
    fn run(mut self) {
        while let Some(formed) = self.next_batch() {
            self.dispatch(formed);
        }
    }

    /// Waits until an idle worker and a frame its tenant's share allows are both there, then
    /// forms the batch. None once the engine is closed and every frame was taken.
    fn next_batch(&mut self) -> Option<Formed> {
        let inbox = self.inbox.clone();
        let mut state = inbox.lock();
        loop {
            let now = Instant::now();
            self.take_finished(&mut state, now);
            if state.waiting.is_empty() && !state.open {
                return None;
            }
            let mut until = None;
            if let Some(&worker) = self.free.last() {
                let active = self.shares.active(state.waiting.tenants(), now).len();
                let cap = self.shares.cap(active);
                let capped: HashSet<Tenant> = state
                    .waiting
                    .tenants()
                    .filter(|t| self.shares.holding(t) >= cap)
                    .cloned()
                    .collect();
                if let Some(first) = state.waiting.pop(&HashSet::new(), |t| !capped.contains(t)) {
                    self.free.pop();
                    let (jobs, state) = self.fill(&inbox, state, first, &capped);
                    let alone = jobs.len() == 1
                        && self.shares.busy_workers() == 0
                        && state.waiting.is_empty()
                        && active <= 1;
                    return Some(Formed {
                        worker,
                        jobs,
                        alone,
                        active,
                    });
                }
                if !state.waiting.is_empty() {
                    // Every waiting frame's tenant holds its share: keep the worker for the
                    // others, until a worker finishes, another tenant's frame comes, or an
                    // idle tenant stops counting as active.
                    self.metrics.share_deferrals.inc();
                    until = self.shares.next_expiry(now);
                }
            }
            state = inbox.wait(state, until);
        }
    }

    /// Adds frames to a batch that starts with `first`: up to `max_batch_size`, of tenants not
    /// in `capped`, waiting up to `max_queue_delay` for more.
    fn fill<'a>(
        &self,
        inbox: &'a Inbox,
        mut state: MutexGuard<'a, InboxState>,
        first: Job,
        capped: &HashSet<Tenant>,
    ) -> (Vec<Job>, MutexGuard<'a, InboxState>) {
        let max_batch = self.config.max_batch_size.max(1);
        let window_end = Instant::now() + self.config.max_queue_delay;
        let mut in_batch: HashSet<(Arc<str>, u32)> = HashSet::from([first.key()]);
        let mut batch = Vec::with_capacity(max_batch);
        batch.push(first);
        while batch.len() < max_batch {
            if let Some(job) = state.waiting.pop(&in_batch, |t| !capped.contains(t)) {
                in_batch.insert(job.key());
                batch.push(job);
                continue;
            }
            // Nothing else can join: wait for more within the batching window, if any.
            if Instant::now() >= window_end || !state.open {
                break;
            }
            state = inbox.wait(state, Some(window_end));
        }
        self.metrics.queue_depth.sub(batch.len() as i64);
        (batch, state)
    }

    /// Workers that finished since the last look become idle; their tenants hold one fewer.
    fn take_finished(&mut self, state: &mut InboxState, now: Instant) {
        for worker in std::mem::take(&mut state.finished) {
            for t in self.shares.release(worker, now) {
                self.metrics
                    .tenant_workers
                    .record(t.name(), self.shares.holding(&t), false);
            }
            self.free.push(worker);
        }
    }

    /// Answers the stale frames and hands the rest to the worker.
    fn dispatch(&mut self, formed: Formed) {
        let Formed {
            worker,
            jobs,
            alone,
            active,
        } = formed;
        let now = Instant::now();
        let (live, stale): (Vec<Job>, Vec<Job>) = jobs.into_iter().partition(|j| j.deadline > now);
        for job in stale {
            let waited = now.duration_since(job.enqueued);
            job.reject(ServiceError::DeadlineExceeded(format!(
                "frame dropped after {} ms waiting in the queue (past its deadline)",
                waited.as_millis()
            )));
        }
        if live.is_empty() {
            self.free.push(worker);
            return;
        }
        let tenants: Vec<Tenant> = live.iter().map(|j| j.session.owner.clone()).collect();
        self.shares.assign(worker, tenants.clone());
        for t in &tenants {
            self.metrics
                .tenant_workers
                .record(t.name(), self.shares.holding(t), active > 1);
        }
        let batch = Batch { jobs: live, alone };
        if let Err(mpsc::SendError(batch)) = self.workers[worker].send(batch) {
            self.shares.release(worker, now);
            for job in batch.jobs {
                job.reject(ServiceError::Internal(format!(
                    "worker {worker} has stopped"
                )));
            }
        }
    }
}

fn worker_loop(
    index: usize,
    mut worker: Box<dyn BackendWorker>,
    batches: Receiver<Batch>,
    inbox: &Inbox,
    metrics: &Metrics,
) {
    for mut batch in batches {
        run_batch(index, worker.as_mut(), &mut batch, metrics);
        inbox.finished(index);
    }
}

fn run_batch(index: usize, worker: &mut dyn BackendWorker, batch: &mut Batch, metrics: &Metrics) {
    metrics.workers_busy.inc();
    let started = Instant::now();
    let alone = batch.alone;
    let batch = &mut batch.jobs;
    let n = batch.len();
    let results = {
        let mut items: Vec<BatchItem<'_>> = batch
            .iter_mut()
            .map(|job| BatchItem {
                session_id: &job.session.id,
                state: &mut job.target.state,
                frame: &job.frame,
                oracle: job.oracle.as_ref(),
                alone,
            })
            .collect();
        // Backends catch a panic per frame; this catches one in a whole-batch step, which must
        // not take the worker (and every later frame) down with it.
        std::panic::catch_unwind(AssertUnwindSafe(|| worker.step_batch(&mut items)))
    };
    let inference = started.elapsed();
    metrics.workers_busy.dec();
    metrics.execution_count.inc();
    metrics.inference_count.add(n as u64);
    metrics.batch_size.observe(n as f64);
    metrics.inference_seconds.observe_duration(inference);
    let results: Vec<Result<StepResult, ServiceError>> = match results {
        Ok(r) if r.len() == n => r,
        Ok(r) => {
            let msg = format!("worker {index} returned {} results for {n} frames", r.len());
            (0..n)
                .map(|_| Err(ServiceError::Internal(msg.clone())))
                .collect()
        }
        Err(_) => {
            tracing::error!(
                worker = index,
                frames = n,
                "batch step panicked; closing its sessions"
            );
            batch
                .iter()
                .map(|job| Err(step_panicked(&job.session.id)))
                .collect()
        }
    };
    for (job, result) in batch.drain(..).zip(results) {
        let queue = started.saturating_duration_since(job.enqueued);
        metrics.queue_seconds.observe_duration(queue);
        job.complete(result, queue, inference, n);
    }
}
