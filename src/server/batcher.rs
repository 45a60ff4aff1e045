//! The execution engine: a bounded queue, a dynamic batcher and N worker threads.
//!
//! Frames enter a bounded queue (`try_send`: a full queue is RESOURCE_EXHAUSTED at once, never a
//! wait). The batcher thread waits for an idle worker, then takes the oldest frame and, up to
//! `max_batch_size`, whatever else arrives within `max_queue_delay` (Triton's dynamic batcher;
//! with no delay it takes what is already queued, as TEI does). A batch never holds two frames of
//! one session (Triton's "oldest" sequence strategy): a later frame of a session already in the
//! batch waits for the next one. Frames past their deadline are answered DEADLINE_EXCEEDED
//! instead of stepped. Workers are plain threads, so the CPU-bound tracker step never runs on
//! the async runtime.

use std::collections::HashSet;
use std::panic::AssertUnwindSafe;
use std::sync::mpsc::{self, Receiver, Sender, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::backend::{BackendWorker, BatchItem, StepResult, TrackerBackend, step_panicked};
use super::error::ServiceError;
use super::fair::FairQueue;
use super::metrics::Metrics;
use super::session::Job;

#[derive(Debug, Clone, Copy)]
pub struct EngineConfig {
    pub workers: usize,
    pub max_batch_size: usize,
    pub max_queue_delay: Duration,
    pub max_queue_size: usize,
}

pub struct Engine {
    queue: Mutex<Option<SyncSender<Job>>>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    metrics: Arc<Metrics>,
    max_queue_size: usize,
}

impl Engine {
    /// Creates the workers (failing if the backend cannot) and starts the threads.
    pub fn start(
        backend: &dyn TrackerBackend,
        config: EngineConfig,
        metrics: Arc<Metrics>,
    ) -> Result<Engine, ServiceError> {
        let workers = config.workers.max(1);
        let (queue_tx, queue_rx) = mpsc::sync_channel::<Job>(config.max_queue_size.max(1));
        let (idle_tx, idle_rx) = mpsc::channel::<usize>();
        let mut batch_txs = Vec::with_capacity(workers);
        let mut threads = Vec::with_capacity(workers + 1);
        for index in 0..workers {
            let worker = backend.new_worker(index)?;
            let (batch_tx, batch_rx) = mpsc::channel::<Vec<Job>>();
            batch_txs.push(batch_tx);
            let idle_tx = idle_tx.clone();
            let metrics = metrics.clone();
            let handle = std::thread::Builder::new()
                .name(format!("bevtrack-worker-{index}"))
                .spawn(move || worker_loop(index, worker, batch_rx, idle_tx, &metrics))
                .map_err(|e| ServiceError::Internal(format!("cannot start worker {index}: {e}")))?;
            threads.push(handle);
        }
        drop(idle_tx);
        let batcher_metrics = metrics.clone();
        let handle = std::thread::Builder::new()
            .name("bevtrack-batcher".to_string())
            .spawn(move || batcher_loop(config, queue_rx, idle_rx, batch_txs, &batcher_metrics))
            .map_err(|e| ServiceError::Internal(format!("cannot start the batcher: {e}")))?;
        threads.push(handle);
        Ok(Engine {
            queue: Mutex::new(Some(queue_tx)),
            threads: Mutex::new(threads),
            metrics,
            max_queue_size: config.max_queue_size.max(1),
        })
    }

    /// Queues a frame, or says why it was refused (the job is dropped, releasing its session).
    pub fn submit(&self, job: Job) -> Result<(), ServiceError> {
        let sender = self
            .queue
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        let Some(sender) = sender else {
            return Err(ServiceError::Unavailable(
                "the server is shutting down".to_string(),
            ));
        };
        // Count before sending: the batcher may take the job (and decrement) at once.
        self.metrics.queue_depth.inc();
        match sender.try_send(job) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => {
                self.metrics.queue_depth.dec();
                Err(ServiceError::overloaded(format!(
                    "the frame queue is full ({} frames); retry later",
                    self.max_queue_size
                )))
            }
            Err(TrySendError::Disconnected(_)) => {
                self.metrics.queue_depth.dec();
                Err(ServiceError::Unavailable(
                    "the server is shutting down".to_string(),
                ))
            }
        }
    }

    /// Stops taking frames; queued frames are still stepped. Then waits up to `timeout` for the
    /// batcher and workers to finish. Returns false if they did not finish in time.
    pub fn shutdown(&self, timeout: Duration) -> bool {
        self.queue
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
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

fn batcher_loop(
    config: EngineConfig,
    queue: Receiver<Job>,
    idle: Receiver<usize>,
    workers: Vec<Sender<Vec<Job>>>,
    metrics: &Metrics,
) {
    let max_batch = config.max_batch_size.max(1);
    // Frames taken off the channel and not yet batched, in their tenants' turns.
    let mut waiting = FairQueue::default();
    // A worker whose batch turned out to be all stale: still idle, use it for the next one.
    let mut idle_worker: Option<usize> = None;
    loop {
        let worker = match idle_worker.take() {
            Some(w) => w,
            None => match idle.recv() {
                Ok(w) => w,
                Err(_) => return,
            },
        };
        if waiting.is_empty() {
            match queue.recv() {
                Ok(job) => waiting.push(job),
                Err(_) => return,
            }
        }
        waiting.extend(queue.try_iter());
        let mut in_batch: HashSet<Arc<str>> = HashSet::new();
        let mut batch = Vec::with_capacity(max_batch);
        let window_end = Instant::now() + config.max_queue_delay;
        while batch.len() < max_batch {
            if let Some(job) = waiting.pop(&in_batch) {
                in_batch.insert(job.session.id.clone());
                batch.push(job);
                continue;
            }
            // Nothing else can join: wait for more within the batching window, if any.
            let wait = window_end.saturating_duration_since(Instant::now());
            match queue.recv_timeout(wait) {
                Ok(job) => waiting.push(job),
                Err(_) => break,
            }
        }
        metrics.queue_depth.sub(batch.len() as i64);

        let now = Instant::now();
        let (live, stale): (Vec<Job>, Vec<Job>) = batch.into_iter().partition(|j| j.deadline > now);
        for job in stale {
            let waited = now.duration_since(job.received);
            job.reject(ServiceError::DeadlineExceeded(format!(
                "frame dropped after {} ms waiting in the queue (past its deadline)",
                waited.as_millis()
            )));
        }
        if live.is_empty() {
            idle_worker = Some(worker);
            continue;
        }
        if let Err(mpsc::SendError(batch)) = workers[worker].send(live) {
            for job in batch {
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
    batches: Receiver<Vec<Job>>,
    idle: Sender<usize>,
    metrics: &Metrics,
) {
    if idle.send(index).is_err() {
        return;
    }
    for mut batch in batches {
        run_batch(index, worker.as_mut(), &mut batch, metrics);
        if idle.send(index).is_err() {
            return;
        }
    }
}

fn run_batch(
    index: usize,
    worker: &mut dyn BackendWorker,
    batch: &mut Vec<Job>,
    metrics: &Metrics,
) {
    metrics.workers_busy.inc();
    let started = Instant::now();
    let n = batch.len();
    let alone = n == 1 && metrics.workers_busy.get() == 1 && metrics.queue_depth.get() == 0;
    let results = {
        let mut items: Vec<BatchItem<'_>> = batch
            .iter_mut()
            .map(|job| BatchItem {
                session_id: &job.session.id,
                state: &mut job.slot.state,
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
