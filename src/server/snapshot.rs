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
use super::session::{ReplyBody, Session, SessionSlot, Timing, TrackReply};
use super::target::{TargetReply, TargetResult};
use super::target_input::TargetSettings;
use crate::config::cli_name;
use crate::geometry::Box3;
use crate::kitti::ObjectClass;
use crate::tracker::snapshot::{self, TrackMessage, box_values};
use crate::tracker::{ReacquireMode, TrackState, TrackerConfig, TrackerState};

/// The snapshot format of a single-target session: this server writes and reads it.
pub const SNAPSHOT_VERSION: u32 = 1;

/// The format of a multi-target session's snapshot (version 1 and its targets): a server of
/// version 1 only says it cannot read it.
pub const MULTI_TARGET_SNAPSHOT_VERSION: u32 = 2;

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
    /// A single-target session's track.
    #[prost(message, optional, tag = "11")]
    pub tracker: Option<TrackMessage>,
    /// A multi-target session's targets, in join order (version 2).
    #[prost(message, repeated, tag = "12")]
    pub targets: Vec<TargetRecord>,
    /// The settings its later targets take unless they set their own (version 2).
    #[prost(message, optional, tag = "13")]
    pub defaults: Option<DefaultsRecord>,
}

/// One target of a multi-target session.
#[derive(Clone, PartialEq, Message)]
pub struct TargetRecord {
    #[prost(string, tag = "1")]
    pub id: String,
    #[prost(string, tag = "2")]
    pub class: String,
    #[prost(uint64, tag = "3")]
    pub seed: u64,
    #[prost(uint32, tag = "4")]
    pub top_k: u32,
    #[prost(string, optional, tag = "5")]
    pub reacquire: Option<String>,
    /// Its settings and model set, as the session's `fingerprint` is for a single target.
    #[prost(string, tag = "6")]
    pub fingerprint: String,
    #[prost(message, optional, tag = "7")]
    pub last: Option<ReplyMessage>,
    #[prost(message, optional, tag = "8")]
    pub tracker: Option<TrackMessage>,
}

/// A multi-target session's default target settings, in their CLI spellings.
#[derive(Clone, PartialEq, Message)]
pub struct DefaultsRecord {
    #[prost(string, optional, tag = "1")]
    pub class: Option<String>,
    #[prost(uint64, optional, tag = "2")]
    pub seed: Option<u64>,
    #[prost(uint32, optional, tag = "3")]
    pub top_k: Option<u32>,
    #[prost(string, optional, tag = "4")]
    pub search: Option<String>,
    #[prost(uint32, optional, tag = "5")]
    pub candidates: Option<u32>,
    #[prost(string, optional, tag = "6")]
    pub aggregation: Option<String>,
    #[prost(string, optional, tag = "7")]
    pub scorer: Option<String>,
    #[prost(string, optional, tag = "8")]
    pub reacquire: Option<String>,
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
    pub multi_target: bool,
    pub defaults: TargetSettings,
    pub last_seq: u64,
    pub last_reply: TrackReply,
    /// A single-target session's one target (empty id), or a multi-target session's.
    pub targets: Vec<TargetSnapshot>,
}

/// One target of a snapshot.
#[derive(Debug, Clone)]
pub struct TargetSnapshot {
    pub id: String,
    pub class: Option<ObjectClass>,
    pub seed: u64,
    pub top_k: u32,
    pub reacquire: Option<ReacquireMode>,
    /// What its steps depend on besides its state (`TrackerBackend::fingerprint`).
    pub fingerprint: String,
    pub last: TargetResult,
    pub tracker: TrackerState,
}

fn micros(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

fn reply_message(timestamp_us: i64, r: &TargetResult) -> ReplyMessage {
    ReplyMessage {
        timestamp_us,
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
    }
}

fn class_name(class: Option<ObjectClass>) -> String {
    class.map(|c| c.as_str().to_string()).unwrap_or_default()
}

/// Session `session` with its slot as one snapshot; `fingerprint` names the settings and
/// model set a target of `class` runs under.
pub fn encode(
    session: &Session,
    slot: &SessionSlot,
    fingerprint: impl Fn(Option<ObjectClass>) -> Arc<str>,
) -> Vec<u8> {
    let ts = slot.last_reply.timestamp_us;
    let mut record = SessionRecord {
        version: SNAPSHOT_VERSION,
        session_id: session.id.to_string(),
        owner: session.owner.name().to_string(),
        class: class_name(session.class),
        seed: session.seed,
        top_k: session.top_k,
        reacquire: session.reacquire.as_ref().map(cli_name),
        fingerprint: fingerprint(session.class).to_string(),
        last_seq: slot.last_seq,
        last_reply: None,
        tracker: None,
        targets: Vec::new(),
        defaults: None,
    };
    if session.multi_target {
        record.version = MULTI_TARGET_SNAPSHOT_VERSION;
        record.defaults = Some(defaults_record(&session.defaults));
        record.targets = slot
            .targets
            .iter()
            .map(|t| TargetRecord {
                id: t.id.to_string(),
                class: class_name(t.class),
                seed: t.seed,
                top_k: t.top_k,
                reacquire: t.reacquire.as_ref().map(cli_name),
                fingerprint: fingerprint(t.class).to_string(),
                last: Some(reply_message(ts, &t.last)),
                tracker: Some(t.state.tracker.to_message()),
            })
            .collect();
    } else if let Some(t) = slot.targets.first() {
        record.last_reply = Some(reply_message(ts, &t.last));
        record.tracker = Some(t.state.tracker.to_message());
    }
    record.encode_to_vec()
}

fn defaults_record(d: &TargetSettings) -> DefaultsRecord {
    DefaultsRecord {
        class: d.class.map(|c| c.as_str().to_string()),
        seed: d.seed,
        top_k: d.top_k,
        search: d.search.as_ref().map(cli_name),
        candidates: d.candidates.map(|n| n as u32),
        aggregation: d.aggregation.as_ref().map(cli_name),
        scorer: d.scorer.as_ref().map(cli_name),
        reacquire: d.reacquire.as_ref().map(cli_name),
    }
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
    let multi_target = match record.version {
        SNAPSHOT_VERSION => false,
        MULTI_TARGET_SNAPSHOT_VERSION => true,
        other => {
            return Err(ServiceError::FailedPrecondition(format!(
                "the stored snapshot of session {id:?} is of format version {other}, and this server reads versions {SNAPSHOT_VERSION} and {MULTI_TARGET_SNAPSHOT_VERSION}; resume it on a server of the release that wrote it"
            )));
        }
    };
    if record.session_id != id {
        return Err(corrupt(format!(
            "it is the snapshot of session {:?}",
            record.session_id
        )));
    }
    let read =
        |what: &str, m: Option<&TrackMessage>| track_of(what, m, config, limits).map_err(corrupt);
    let class = class_of(&record.class).map_err(corrupt)?;
    let reacquire = reacquire_of(record.reacquire.as_deref()).map_err(corrupt)?;
    let (targets, last_reply) = if multi_target {
        if record.targets.len() > limits.max_targets {
            return Err(corrupt(format!(
                "{} targets, more than the {} a session may follow here",
                record.targets.len(),
                limits.max_targets
            )));
        }
        let mut targets = Vec::with_capacity(record.targets.len());
        for (i, t) in record.targets.iter().enumerate() {
            let what = format!("target {i} ({:?})", t.id);
            let last = t
                .last
                .as_ref()
                .ok_or_else(|| corrupt(format!("{what} has no last result")))?;
            targets.push(TargetSnapshot {
                id: t.id.clone(),
                class: class_of(&t.class).map_err(corrupt)?,
                seed: t.seed,
                top_k: t.top_k,
                reacquire: reacquire_of(t.reacquire.as_deref()).map_err(corrupt)?,
                fingerprint: t.fingerprint.clone(),
                last: result_of(last).map_err(|e| corrupt(format!("{what}: {e}")))?,
                tracker: read(&what, t.tracker.as_ref())?,
            });
        }
        let lines = targets
            .iter()
            .map(|t| TargetReply {
                id: t.id.as_str().into(),
                joined: false,
                result: Ok(t.last.clone()),
            })
            .collect();
        let reply = TrackReply {
            session_id: Arc::from(id),
            seq: record.last_seq,
            timestamp_us: record.last_reply.as_ref().map_or(0, |r| r.timestamp_us),
            timing: Timing::default(),
            batch_size: 0,
            body: ReplyBody::Multi(lines),
        };
        (targets, reply)
    } else {
        let m = record
            .last_reply
            .as_ref()
            .ok_or_else(|| corrupt("the last reply is missing".to_string()))?;
        let last = result_of(m).map_err(corrupt)?;
        let reply = TrackReply {
            session_id: Arc::from(id),
            seq: record.last_seq,
            timestamp_us: m.timestamp_us,
            timing: last.timing,
            batch_size: m.batch_size,
            body: ReplyBody::Single(last.clone()),
        };
        let target = TargetSnapshot {
            id: String::new(),
            class,
            seed: record.seed,
            top_k: record.top_k,
            reacquire,
            fingerprint: record.fingerprint.clone(),
            last,
            tracker: read("the session", record.tracker.as_ref())?,
        };
        (vec![target], reply)
    };
    let defaults = match &record.defaults {
        Some(d) => settings_of(d).map_err(corrupt)?,
        None => TargetSettings::default(),
    };
    Ok(SessionSnapshot {
        owner: record.owner,
        class,
        seed: record.seed,
        top_k: record.top_k,
        reacquire,
        multi_target,
        defaults,
        last_seq: record.last_seq,
        last_reply,
        targets,
    })
}

fn class_of(name: &str) -> Result<Option<ObjectClass>, String> {
    match name {
        "" => Ok(None),
        name => ObjectClass::from_str(name)
            .map(Some)
            .map_err(|_| format!("unknown class {name:?}")),
    }
}

fn choice_of<T: clap::ValueEnum>(what: &str, name: Option<&str>) -> Result<Option<T>, String> {
    name.map(|m| T::from_str(m, false).map_err(|_| format!("unknown {what} {m:?}")))
        .transpose()
}

fn reacquire_of(name: Option<&str>) -> Result<Option<ReacquireMode>, String> {
    choice_of("re-acquisition mode", name)
}

fn settings_of(d: &DefaultsRecord) -> Result<TargetSettings, String> {
    Ok(TargetSettings {
        class: d.class.as_deref().map(class_of).transpose()?.flatten(),
        seed: d.seed,
        top_k: d.top_k,
        search: choice_of("search", d.search.as_deref())?,
        candidates: d.candidates.map(|n| n as usize),
        aggregation: choice_of("aggregation", d.aggregation.as_deref())?,
        scorer: choice_of("scorer", d.scorer.as_deref())?,
        reacquire: reacquire_of(d.reacquire.as_deref())?,
    })
}

/// A stored track, checked: its crops against the point limit, its boxes against the box
/// limits.
fn track_of(
    what: &str,
    m: Option<&TrackMessage>,
    config: &TrackerConfig,
    limits: InputLimits,
) -> Result<TrackerState, String> {
    let m = m.ok_or_else(|| format!("the tracker state of {what} is missing"))?;
    let tracker = TrackerState::from_message(m, config, limits.max_points)
        .map_err(|e| format!("{what}: {e}"))?;
    let boxes = std::iter::once(("last_box", tracker.last_box)).chain(
        tracker
            .watch
            .as_ref()
            .and_then(|w| w.anchor_box())
            .map(|b| ("watch.anchor_box", b)),
    );
    for (field, b) in boxes {
        validate_box(field, b, limits).map_err(|e| format!("{what}: {e}"))?;
    }
    Ok(tracker)
}

fn box_of(field: &str, v: &[f64]) -> Result<Box3, String> {
    snapshot::box_of(field, v).map_err(|e| e.to_string())
}

fn result_of(m: &ReplyMessage) -> Result<TargetResult, String> {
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
    Ok(TargetResult {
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
