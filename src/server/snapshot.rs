//! A session as bytes, for the state store (`store.rs`): who owns it, its settings, the last
//! applied frame and its answer (replayed to a client that resends it), and the track itself
//! ([`TrackerState`]). Protobuf (prost) with a version number first: a server reads only its
//! own version, and says which one it found otherwise. Every field is checked on the way in,
//! so a corrupt snapshot fails its own session with DATA_LOSS and nothing else.

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use prost::Message;

use super::error::ServiceError;
use super::input::{InputLimits, validate_box};
use super::session::{Session, SessionSlot, Timing, TrackReply};
use crate::config::cli_name;
use crate::geometry::Box3;
use crate::kitti::ObjectClass;
use crate::tracker::snapshot::{self, TrackMessage, box_values};
use crate::tracker::{ReacquireMode, TrackState, TrackerConfig, TrackerState};

/// The snapshot format this server writes and reads.
pub const SNAPSHOT_VERSION: u32 = 1;

/// Snapshots larger than this are not read: a track's model is at most `model_max_points`
/// points (8,192 by default, 128 KiB), its crops at most a frame's points.
pub const MAX_SNAPSHOT_BYTES: usize = 64 << 20;

#[derive(Clone, PartialEq, Message)]
pub struct SessionRecord {
    #[prost(uint32, tag = "1")]
    pub version: u32,
    #[prost(string, tag = "2")]
    pub session_id: String,
    /// The tenant that created the session: only it may resume the session elsewhere.
    #[prost(string, tag = "3")]
    pub owner: String,
    /// KITTI class spelling, or empty.
    #[prost(string, tag = "4")]
    pub class: String,
    #[prost(uint64, tag = "5")]
    pub seed: u64,
    #[prost(uint32, tag = "6")]
    pub top_k: u32,
    /// The session's own re-acquisition mode, when it chose one.
    #[prost(string, optional, tag = "7")]
    pub reacquire: Option<String>,
    /// The tracker settings and model set it runs under (`TrackerBackend::fingerprint`).
    #[prost(string, tag = "8")]
    pub fingerprint: String,
    #[prost(uint64, tag = "9")]
    pub last_seq: u64,
    #[prost(message, optional, tag = "10")]
    pub last_reply: Option<ReplyMessage>,
    #[prost(message, optional, tag = "11")]
    pub tracker: Option<TrackMessage>,
}

#[derive(Clone, PartialEq, Message)]
pub struct ReplyMessage {
    #[prost(int64, tag = "1")]
    pub timestamp_us: i64,
    /// x, y, z, l, w, h, yaw.
    #[prost(double, repeated, tag = "2")]
    pub pred: Vec<f64>,
    #[prost(float, tag = "3")]
    pub score: f32,
    #[prost(message, repeated, tag = "4")]
    pub candidates: Vec<CandidateMessage>,
    #[prost(uint32, tag = "5")]
    pub num_candidates: u32,
    #[prost(uint64, tag = "6")]
    pub queue_us: u64,
    #[prost(uint64, tag = "7")]
    pub inference_us: u64,
    #[prost(uint64, tag = "8")]
    pub total_us: u64,
    #[prost(uint32, tag = "9")]
    pub batch_size: u32,
    #[prost(float, optional, tag = "10")]
    pub confidence: Option<f32>,
    #[prost(string, tag = "11")]
    pub state: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct CandidateMessage {
    #[prost(double, repeated, tag = "1")]
    pub bbox: Vec<f64>,
    #[prost(float, tag = "2")]
    pub score: f32,
    #[prost(uint32, tag = "3")]
    pub index: u32,
}

/// A decoded snapshot, ready to become a session here.
#[derive(Debug, Clone)]
pub struct SessionSnapshot {
    pub owner: String,
    pub class: Option<ObjectClass>,
    pub seed: u64,
    pub top_k: u32,
    pub reacquire: Option<ReacquireMode>,
    pub fingerprint: String,
    pub last_seq: u64,
    pub last_reply: TrackReply,
    pub tracker: TrackerState,
}

fn micros(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

/// Session `session` with its slot as one snapshot; `fingerprint` names its settings.
pub fn encode(session: &Session, slot: &SessionSlot, fingerprint: &str) -> Vec<u8> {
    let r = &slot.last_reply;
    SessionRecord {
        version: SNAPSHOT_VERSION,
        session_id: session.id.to_string(),
        owner: session.owner.name().to_string(),
        class: session
            .class
            .map(|c| c.as_str().to_string())
            .unwrap_or_default(),
        seed: session.seed,
        top_k: session.top_k,
        reacquire: session.reacquire.as_ref().map(cli_name),
        fingerprint: fingerprint.to_string(),
        last_seq: slot.last_seq,
        last_reply: Some(ReplyMessage {
            timestamp_us: r.timestamp_us,
            pred: box_values(&r.pred),
            score: r.score,
            candidates: r
                .candidates
                .iter()
                .map(|(b, score, index)| CandidateMessage {
                    bbox: box_values(b),
                    score: *score,
                    index: *index,
                })
                .collect(),
            num_candidates: r.num_candidates,
            queue_us: micros(r.timing.queue),
            inference_us: micros(r.timing.inference),
            total_us: micros(r.timing.total),
            batch_size: r.batch_size,
            confidence: r.confidence,
            state: r.state.as_str().to_string(),
        }),
        tracker: Some(slot.state.tracker.to_message()),
    }
    .encode_to_vec()
}

/// The snapshot of session `id` that `bytes` hold, checked against this server's `config` and
/// `limits` (the most points a frame, and so a stored crop, may hold; the boxes a client may
/// send, which the crops and rasters are sized from).
pub fn decode(
    id: &str,
    bytes: &[u8],
    config: &TrackerConfig,
    limits: InputLimits,
) -> Result<SessionSnapshot, ServiceError> {
    let corrupt = |why: String| {
        ServiceError::DataLoss(format!(
            "the stored snapshot of session {id:?} cannot be read ({why}); start the session again"
        ))
    };
    if bytes.len() > MAX_SNAPSHOT_BYTES {
        return Err(corrupt(format!(
            "{} bytes, more than the {MAX_SNAPSHOT_BYTES} a snapshot may have",
            bytes.len()
        )));
    }
    let record =
        SessionRecord::decode(bytes).map_err(|e| corrupt(format!("not a snapshot: {e}")))?;
    if record.version != SNAPSHOT_VERSION {
        return Err(ServiceError::FailedPrecondition(format!(
            "the stored snapshot of session {id:?} is of format version {}, and this server reads version {SNAPSHOT_VERSION}; resume it on a server of the release that wrote it",
            record.version
        )));
    }
    if record.session_id != id {
        return Err(corrupt(format!(
            "it is the snapshot of session {:?}",
            record.session_id
        )));
    }
    let class = match record.class.as_str() {
        "" => None,
        name => Some(
            ObjectClass::from_str(name).map_err(|_| corrupt(format!("unknown class {name:?}")))?,
        ),
    };
    let reacquire = record
        .reacquire
        .as_deref()
        .map(|m| {
            <ReacquireMode as clap::ValueEnum>::from_str(m, false)
                .map_err(|_| corrupt(format!("unknown re-acquisition mode {m:?}")))
        })
        .transpose()?;
    let tracker = record
        .tracker
        .as_ref()
        .ok_or_else(|| corrupt("the tracker state is missing".to_string()))?;
    let tracker = TrackerState::from_message(tracker, config, limits.max_points)
        .map_err(|e| corrupt(e.to_string()))?;
    let boxes = std::iter::once(("last_box", tracker.last_box)).chain(
        tracker
            .watch
            .as_ref()
            .and_then(|w| w.anchor_box())
            .map(|b| ("watch.anchor_box", b)),
    );
    for (field, b) in boxes {
        validate_box(field, b, limits).map_err(|e| corrupt(e.to_string()))?;
    }
    let reply = record
        .last_reply
        .as_ref()
        .ok_or_else(|| corrupt("the last reply is missing".to_string()))?;
    let last_reply = reply_of(id, record.last_seq, reply).map_err(corrupt)?;
    Ok(SessionSnapshot {
        owner: record.owner,
        class,
        seed: record.seed,
        top_k: record.top_k,
        reacquire,
        fingerprint: record.fingerprint,
        last_seq: record.last_seq,
        last_reply,
        tracker,
    })
}

fn box_of(field: &str, v: &[f64]) -> Result<Box3, String> {
    snapshot::box_of(field, v).map_err(|e| e.to_string())
}

fn reply_of(id: &str, seq: u64, m: &ReplyMessage) -> Result<TrackReply, String> {
    let state = [
        TrackState::Tracking,
        TrackState::Lost,
        TrackState::Reacquired,
    ]
    .into_iter()
    .find(|s| s.as_str() == m.state)
    .ok_or_else(|| format!("last reply state {:?} is not one of the three", m.state))?;
    let candidates = m
        .candidates
        .iter()
        .enumerate()
        .map(|(i, c)| {
            Ok((
                box_of(&format!("last reply candidate {i}"), &c.bbox)?,
                c.score,
                c.index,
            ))
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(TrackReply {
        session_id: Arc::from(id),
        seq,
        timestamp_us: m.timestamp_us,
        pred: box_of("last reply box", &m.pred)?,
        score: m.score,
        candidates,
        num_candidates: m.num_candidates,
        timing: Timing {
            queue: Duration::from_micros(m.queue_us),
            inference: Duration::from_micros(m.inference_us),
            total: Duration::from_micros(m.total_us),
        },
        batch_size: m.batch_size,
        confidence: m.confidence,
        state,
    })
}
