//! The failover benchmark: sessions streaming synthetic frames to servers that share a state
//! store, one server killed mid-run by the caller; every session continues on a survivor.
//! Counted: frames answered of those sent, boxes that differ (bit for bit) from an
//! uninterrupted run of the same sessions, and each resume's round trip. Figures are printed
//! by `bench failover`, never asserted.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use super::connect::Fleet;
use super::eval::{Failure, fail_over, open_start, packed};
use super::load::LoadSequence;
use crate::error::{Error, Result};
use crate::geometry::Box3;
use crate::server::grpc::box_to_proto;
use crate::server::proto::{self, track_request};

/// What one failover run saw.
#[derive(Debug, Clone, Default)]
pub struct FailoverReport {
    pub sessions: usize,
    /// Frames each session's track should have, over all sessions.
    pub frames: usize,
    /// Frames answered with a box (after the resumes).
    pub answered: usize,
    /// Boxes that differ from the uninterrupted run's (or, for a frame sent again after a
    /// resume, from its first answer).
    pub different: usize,
    /// Sessions resumed on another server, and each resume's round trip (ms).
    pub resume_ms: Vec<f64>,
    pub seconds: f64,
}

/// One session, resumed on another server when its stream fails.
async fn session(
    fleet: &Fleet,
    id: String,
    seq: &LoadSequence,
    answered: &AtomicUsize,
) -> Result<SessionRun> {
    let routes = fleet.routes(&id);
    let mut at = 0;
    let start = proto::Start {
        session_id: id.clone(),
        object_class: "Car".into(),
        init_box: Some(box_to_proto(&seq.first_box)),
        init_points: Some(packed(&seq.frames[0])),
        seed: Some(7),
        ..Default::default()
    };
    let (mut stream, _) = open_start(fleet, &routes, &mut at, start).await?;
    let mut boxes: Vec<Box3> = Vec::with_capacity(seq.frames.len());
    let mut resumes = Vec::new();
    // Frames answered again after a resume, whose box differs from the first answer.
    let mut replayed_different = 0;
    while boxes.len() + 1 < seq.frames.len() {
        let n = boxes.len() + 1;
        let reply = match stream.call(frame_request(n, seq)).await {
            Ok(r) => r,
            Err(Failure::Stream(e)) if resumes.len() < 4 => {
                let started = Instant::now();
                let (resumed, last) = fail_over(fleet, &routes, &mut at, &id, e).await?;
                resumes.push(started.elapsed().as_secs_f64() * 1e3);
                stream = resumed;
                let stored = last.seq as usize;
                if stored > n {
                    return Err(Error::Server(format!(
                        "session {id:?} resumed at seq {stored}, sent {n}"
                    )));
                }
                // The frame in flight was applied and stored before its server went.
                if stored == n {
                    last
                } else {
                    // Snapshots are written after the answer: the store may lack the last
                    // answered frames. They are sent again and must come back the same.
                    for k in stored + 1..n {
                        let again = stream
                            .call(frame_request(k, seq))
                            .await
                            .map_err(Failure::into_error)?;
                        let b = again.r#box.unwrap_or_default();
                        let b = Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw);
                        if bits(&b) != bits(&boxes[k - 1]) {
                            replayed_different += 1;
                        }
                    }
                    continue;
                }
            }
            Err(f) => return Err(f.into_error()),
        };
        if let Some(e) = reply.error {
            return Err(Error::Server(format!(
                "session {id:?} frame {n}: {}",
                e.message
            )));
        }
        let b = reply
            .r#box
            .ok_or_else(|| Error::Server(format!("session {id:?} frame {n}: no box")))?;
        boxes.push(Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw));
        answered.fetch_add(1, Ordering::Relaxed);
    }
    let _ = stream
        .call(proto::TrackRequest {
            kind: Some(track_request::Kind::End(proto::End {})),
        })
        .await;
    Ok(SessionRun {
        boxes,
        resumes,
        replayed_different,
    })
}

/// What one session of a run saw.
struct SessionRun {
    /// Its boxes by seq (index 0 = seq 1).
    boxes: Vec<Box3>,
    /// Its resumes' round trips (ms).
    resumes: Vec<f64>,
    replayed_different: usize,
}

/// Frame `n` of `seq` as its session sends it.
fn frame_request(n: usize, seq: &LoadSequence) -> proto::TrackRequest {
    proto::TrackRequest {
        kind: Some(track_request::Kind::Frame(proto::Frame {
            seq: n as u64,
            timestamp_us: n as i64 * 100_000,
            points: Some(packed(&seq.frames[n])),
            ..Default::default()
        })),
    }
}

/// Every session, all at once.
async fn all_sessions(
    fleet: &Fleet,
    prefix: &str,
    sequences: &[LoadSequence],
    answered: &Arc<AtomicUsize>,
) -> Result<Vec<SessionRun>> {
    let runs = sequences
        .iter()
        .enumerate()
        .map(|(i, seq)| session(fleet, format!("{prefix}-{i}"), seq, answered));
    futures_util::future::try_join_all(runs).await
}

fn bits(b: &Box3) -> [u64; 7] {
    [b.x, b.y, b.z, b.l, b.w, b.h, b.yaw].map(f64::to_bits)
}

/// Runs `sequences` (one session each) uninterrupted, then again with `kill` called once
/// `kill_after` frames have been answered, and compares.
pub async fn run(
    fleet: &Fleet,
    sequences: &[LoadSequence],
    run_id: &str,
    kill_after: usize,
    kill: impl FnOnce() + Send + 'static,
) -> Result<FailoverReport> {
    let reference =
        all_sessions(fleet, &format!("ref-{run_id}"), sequences, &Arc::default()).await?;
    let answered = Arc::new(AtomicUsize::new(0));
    let watcher = {
        let answered = answered.clone();
        tokio::spawn(async move {
            while answered.load(Ordering::Relaxed) < kill_after {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            kill();
        })
    };
    let started = Instant::now();
    let failed_over = all_sessions(fleet, &format!("fo-{run_id}"), sequences, &answered).await;
    let seconds = started.elapsed().as_secs_f64();
    watcher.abort();
    let failed_over = failed_over?;
    let mut report = FailoverReport {
        sessions: sequences.len(),
        frames: sequences.iter().map(|s| s.frames.len() - 1).sum(),
        seconds,
        ..Default::default()
    };
    for (want, got) in reference.iter().zip(&failed_over) {
        report.answered += got.boxes.len();
        report.different += got.replayed_different
            + want
                .boxes
                .iter()
                .zip(&got.boxes)
                .filter(|(a, b)| bits(a) != bits(b))
                .count();
        report.resume_ms.extend(&got.resumes);
    }
    Ok(report)
}
