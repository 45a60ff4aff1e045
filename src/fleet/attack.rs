//! The adversarial suite: what hostile or broken clients send, each case with the answers it
//! may get, run against a live server beside a [`bystander`] session whose frames must keep
//! flowing with the same boxes as on an idle server. `bevtrack bench attack` prints the cases,
//! the server's memory and the bystander's latency; the service tests assert every answer.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use bytes::Bytes;
use tokio::io::AsyncWriteExt;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use super::connect::Fleet;
use super::eval::packed;
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};
use crate::server::error::grpc_code_name;
use crate::server::grpc::box_to_proto;
use crate::server::proto::{self, track_request};
use crate::tracker::synthetic::{SceneSpec, moving_object_sequence};

/// A server under attack: its gRPC fleet handle and its HTTP address.
#[derive(Clone)]
pub struct Target {
    pub fleet: Fleet,
    pub http: SocketAddr,
    pub api_key: Option<String>,
    /// Whether the server runs the learned models (some answers depend on it).
    pub learned: bool,
}

/// How hard the suite pushes.
#[derive(Debug, Clone, Copy)]
pub struct Scale {
    /// Sessions created and never used or closed.
    pub abandoned_sessions: usize,
    /// How long one session gets a frame every millisecond.
    pub flood: Duration,
    /// Streams and connections opened and left hanging.
    pub hanging: usize,
}

impl Scale {
    /// What the issue that asked for the suite names: 10,000 abandoned sessions, and so on.
    pub const FULL: Scale = Scale {
        abandoned_sessions: 10_000,
        flood: Duration::from_secs(2),
        hanging: 100,
    };
}

/// One case: the answers it got, counted by gRPC code name ("OK" for success).
#[derive(Debug, Clone)]
pub struct CaseReport {
    pub name: &'static str,
    pub expected: &'static [&'static str],
    pub seen: BTreeMap<String, u64>,
    pub seconds: f64,
    /// When the case ran, to read the bystander's latency during it.
    pub began: Instant,
}

impl CaseReport {
    /// Every answer is one the case allows, and there was at least one.
    pub fn passed(&self) -> bool {
        !self.seen.is_empty()
            && self
                .seen
                .keys()
                .all(|code| self.expected.contains(&code.as_str()))
    }
}

const OK: &str = "OK";
const INVALID: &str = "INVALID_ARGUMENT";
const TOO_LARGE: &str = "OUT_OF_RANGE";
const EXHAUSTED: &str = "RESOURCE_EXHAUSTED";
const OUT_OF_ORDER: &str = "FAILED_PRECONDITION";
const DEADLINE: &str = "DEADLINE_EXCEEDED";

type Answer = std::result::Result<(), String>;

fn code_of(status: &tonic::Status) -> String {
    grpc_code_name(status.code()).to_string()
}

fn grpc<T>(r: std::result::Result<T, tonic::Status>) -> Answer {
    r.map(|_| ()).map_err(|s| code_of(&s))
}

fn count(answers: impl IntoIterator<Item = Answer>) -> BTreeMap<String, u64> {
    let mut seen = BTreeMap::new();
    for a in answers {
        *seen
            .entry(a.err().unwrap_or_else(|| OK.to_string()))
            .or_insert(0) += 1;
    }
    seen
}

fn small_cloud(n: usize) -> PointCloud {
    PointCloud {
        points: (0..n)
            .map(|i| {
                [
                    10.0 + (i % 40) as f32 * 0.05,
                    (i / 40 % 20) as f32 * 0.05,
                    -0.9,
                    0.3,
                ]
            })
            .collect(),
    }
}

fn car_box() -> Box3 {
    Box3::new([10.5, 0.5, -0.9], [4.0, 1.7, 1.5], 0.0)
}

fn start(id: &str, b: Box3) -> proto::Start {
    proto::Start {
        session_id: id.to_string(),
        object_class: "Car".to_string(),
        init_box: Some(box_to_proto(&b)),
        init_points: Some(packed(&small_cloud(200))),
        seed: Some(1),
        ..Default::default()
    }
}

fn frame(seq: u64, cloud: &PointCloud) -> proto::Frame {
    proto::Frame {
        seq,
        timestamp_us: seq as i64,
        points: Some(packed(cloud)),
        ..Default::default()
    }
}

impl Target {
    fn client(&self) -> proto::tracker_client::TrackerClient<tonic::transport::Channel> {
        self.fleet.servers[0].client.clone()
    }

    async fn create(&self, s: proto::Start) -> Answer {
        let request = self
            .fleet
            .request(proto::CreateSessionRequest { start: Some(s) }, None)
            .map_err(|e| e.to_string())?;
        grpc(self.client().create_session(request).await)
    }

    async fn frame(&self, id: &str, f: proto::Frame, top_k: Option<u32>) -> Answer {
        let message = proto::TrackFrameRequest {
            session_id: id.to_string(),
            frame: Some(f),
            top_k,
        };
        let request = self
            .fleet
            .request(message, None)
            .map_err(|e| e.to_string())?;
        grpc(self.client().track_frame(request).await)
    }

    async fn close(&self, id: &str) -> Answer {
        let message = proto::CloseSessionRequest {
            session_id: id.to_string(),
        };
        let request = self
            .fleet
            .request(message, None)
            .map_err(|e| e.to_string())?;
        grpc(self.client().close_session(request).await)
    }
}

/// Runs every case in turn as `target`'s tenant; a case that cannot even be sent is an error.
/// With `other`, a second tenant whose session `other_session` is live, the suite also tries
/// that tenant's session and checks it can still open sessions once the attacker is at its
/// quota.
pub async fn run_suite(
    target: &Target,
    other: Option<(&Target, &str)>,
    scale: Scale,
) -> Result<Vec<CaseReport>> {
    let mut reports = Vec::new();
    macro_rules! case {
        ($name:expr, $expected:expr, $run:expr) => {{
            let started = Instant::now();
            let seen = $run.await?;
            let report = CaseReport {
                name: $name,
                expected: $expected,
                seen,
                seconds: started.elapsed().as_secs_f64(),
                began: started,
            };
            tracing::info!(case = report.name, seen = ?report.seen, passed = report.passed(), "attack case");
            reports.push(report);
        }};
    }
    case!(
        "unphysical boxes (1e5 m, 1e30 m, 1e-30 m, yaw 1e300)",
        &[INVALID],
        unphysical_boxes(target)
    );
    case!(
        "a 1 MB session id on every call",
        &[INVALID],
        long_ids(target)
    );
    case!(
        "top_k 4e9 and 4,096 siamese candidates",
        &[INVALID],
        greedy_settings(target)
    );
    let big_scorer: &[&str] = if target.learned { &[OK] } else { &[INVALID] };
    case!(
        "1,024 siamese candidates on a 2,000-point frame",
        big_scorer,
        big_scorer_batch(target)
    );
    case!(
        "a 60 MB JSON frame of 3.5 M points",
        &[TOO_LARGE],
        huge_json(target)
    );
    case!(
        "8 sessions each sending a 20 MB JSON frame past the point limit",
        &[INVALID],
        parallel_json(target)
    );
    case!(
        "a chunked body past the size limit",
        &[TOO_LARGE],
        chunked_body(target)
    );
    case!(
        "a 4.8 MB gRPC frame (300 k points)",
        &[TOO_LARGE],
        oversized_grpc(target)
    );
    case!(
        "an unparsable protobuf message",
        &[INVALID],
        unparsable_grpc(target)
    );
    case!(
        "a frame every millisecond on one session",
        &[OK, EXHAUSTED, OUT_OF_ORDER, DEADLINE],
        flood(target, scale.flood)
    );
    case!(
        "two streams resuming one session at once",
        // Each stream reads a frame ahead, so the session's two places may be taken.
        &[OK, EXHAUSTED, OUT_OF_ORDER],
        resume_race(target)
    );
    case!(
        "streams and connections left hanging",
        &[OK],
        hanging(target, scale.hanging)
    );
    if let Some((_, session)) = other {
        case!(
            "another tenant's session by its id",
            &["NOT_FOUND"],
            foreign_session(target, session)
        );
    }
    case!(
        "sessions created and abandoned",
        &[OK, EXHAUSTED],
        abandoned(target, scale.abandoned_sessions)
    );
    if let Some((other, _)) = other {
        case!(
            "another tenant opens a session after that",
            &[OK],
            other_tenant_creates(other)
        );
    }
    Ok(reports)
}

async fn unphysical_boxes(t: &Target) -> Result<BTreeMap<String, u64>> {
    let good = car_box();
    let boxes = [
        Box3::new([0.0; 3], [1e5, 1e5, 1.5], 0.0),
        Box3::new([0.0; 3], [1e30, 1.7, 1.5], 0.0),
        Box3::new([0.0; 3], [1e-30, 1.7, 1.5], 0.0),
        Box3::new([1e30, 0.0, 0.0], [good.l, good.w, good.h], 0.0),
        Box3::new(good.center(), [good.l, good.w, good.h], 1e300),
    ];
    let mut answers = Vec::new();
    for (i, b) in boxes.into_iter().enumerate() {
        answers.push(t.create(start(&format!("attack-box-{i}"), b)).await);
    }
    Ok(count(answers))
}

async fn long_ids(t: &Target) -> Result<BTreeMap<String, u64>> {
    let id = "x".repeat(1 << 20);
    let get = t.fleet.request(
        proto::GetSessionRequest {
            session_id: id.clone(),
        },
        None,
    )?;
    let answers = vec![
        t.create(start(&id, car_box())).await,
        grpc(t.client().get_session(get).await),
        t.frame(&id, frame(1, &small_cloud(10)), None).await,
        t.close(&id).await,
    ];
    Ok(count(answers))
}

async fn greedy_settings(t: &Target) -> Result<BTreeMap<String, u64>> {
    let id = "attack-top-k";
    t.create(start(id, car_box()))
        .await
        .map_err(|c| Error::Server(format!("cannot create {id}: {c}")))?;
    let top_k = t
        .frame(id, frame(1, &small_cloud(200)), Some(4_000_000_000))
        .await;
    let mut greedy = start("attack-greedy", car_box());
    greedy.candidates = Some(4096);
    greedy.scorer = Some("siamese".to_string());
    let answers = vec![top_k, t.create(greedy).await];
    let _ = t.close(id).await;
    Ok(count(answers))
}

async fn big_scorer_batch(t: &Target) -> Result<BTreeMap<String, u64>> {
    let id = "attack-1024";
    let mut s = start(id, car_box());
    s.candidates = Some(1024);
    s.scorer = Some("siamese".to_string());
    s.search = Some("kalman".to_string());
    let created = t.create(s).await;
    if created.is_err() {
        return Ok(count([created]));
    }
    let stepped = t.frame(id, frame(1, &small_cloud(2000)), None).await;
    let _ = t.close(id).await;
    Ok(count([stepped]))
}

/// How a raw request sends its body.
#[derive(Clone, Copy)]
enum Framing {
    ContentLength,
    Chunked,
}

/// One HTTP/1.1 POST on its own connection, written by hand: a hostile client does not wait
/// for the server to read its body, so the body is written on one task while the answer is
/// read on another (a polite client library gives up when the server answers early and
/// closes). The answer is the gRPC code name of the JSON error body, or OK.
async fn http_post(t: &Target, path: &str, body: Bytes, framing: Framing) -> Answer {
    let stream = tokio::net::TcpStream::connect(t.http)
        .await
        .map_err(|e| format!("TRANSPORT: {e}"))?;
    let (mut read, mut write) = stream.into_split();
    let mut head = format!(
        "POST {path} HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\nConnection: close\r\n",
        t.http
    );
    if let Some(key) = &t.api_key {
        head.push_str(&format!("Authorization: Bearer {key}\r\n"));
    }
    match framing {
        Framing::ContentLength => head.push_str(&format!("Content-Length: {}\r\n\r\n", body.len())),
        Framing::Chunked => head.push_str("Transfer-Encoding: chunked\r\n\r\n"),
    }
    let writer = tokio::spawn(async move {
        write.write_all(head.as_bytes()).await?;
        match framing {
            Framing::ContentLength => write.write_all(&body).await?,
            Framing::Chunked => {
                for chunk in body.chunks(256 * 1024) {
                    write
                        .write_all(format!("{:x}\r\n", chunk.len()).as_bytes())
                        .await?;
                    write.write_all(chunk).await?;
                    write.write_all(b"\r\n").await?;
                }
                write.write_all(b"0\r\n\r\n").await?;
            }
        }
        // Dropping the write half would half-close the connection, which the server takes
        // as the client leaving; it is dropped when the answer is in.
        std::future::pending::<()>().await;
        std::io::Result::Ok(())
    });
    let mut answer = Vec::new();
    let parsed = loop {
        let mut buf = [0u8; 16 * 1024];
        let n = tokio::io::AsyncReadExt::read(&mut read, &mut buf)
            .await
            .map_err(|e| format!("TRANSPORT: {e}"))?;
        answer.extend_from_slice(&buf[..n]);
        if let Some(done) = parse_answer(&answer) {
            break done;
        }
        if n == 0 {
            break Err(format!(
                "TRANSPORT: the server closed after {} bytes",
                answer.len()
            ));
        }
    };
    writer.abort();
    parsed
}

/// The answer once its head and `Content-Length` body are in: `Some(Ok)` for a 2xx,
/// `Some(Err(code))` otherwise, None while incomplete.
fn parse_answer(bytes: &[u8]) -> Option<Answer> {
    let mut headers = [httparse::EMPTY_HEADER; 32];
    let mut response = httparse::Response::new(&mut headers);
    let head_len = match response.parse(bytes) {
        Ok(httparse::Status::Complete(n)) => n,
        Ok(httparse::Status::Partial) => return None,
        Err(e) => return Some(Err(format!("TRANSPORT: bad HTTP answer: {e}"))),
    };
    let status = response.code.unwrap_or(0);
    let length = response
        .headers
        .iter()
        .find(|h| h.name.eq_ignore_ascii_case("content-length"))
        .and_then(|h| {
            std::str::from_utf8(h.value)
                .ok()?
                .trim()
                .parse::<usize>()
                .ok()
        })
        .unwrap_or(0);
    let body = bytes.get(head_len..head_len + length)?;
    if (200..300).contains(&status) {
        return Some(Ok(()));
    }
    let code = serde_json::from_slice::<serde_json::Value>(body)
        .ok()
        .and_then(|v| v["error"]["code"].as_str().map(str::to_string));
    Some(Err(code.unwrap_or_else(|| format!("HTTP {status}"))))
}

/// A JSON frame body of `n` rows of `[1,2,3]`.
fn json_rows(n: usize) -> Bytes {
    let mut text = String::with_capacity(n * 8 + 32);
    text.push_str("{\"seq\": 1, \"points\": [");
    for i in 0..n {
        if i > 0 {
            text.push(',');
        }
        text.push_str("[1,2,3]");
    }
    text.push_str("]}");
    Bytes::from(text)
}

async fn with_http_session<F, Fut>(t: &Target, id: &str, run: F) -> Result<BTreeMap<String, u64>>
where
    F: FnOnce(String) -> Fut,
    Fut: std::future::Future<Output = Vec<Answer>>,
{
    t.create(start(id, car_box()))
        .await
        .map_err(|c| Error::Server(format!("cannot create {id}: {c}")))?;
    let answers = run(format!("/v1/sessions/{id}/frames")).await;
    let _ = t.close(id).await;
    Ok(count(answers))
}

async fn huge_json(t: &Target) -> Result<BTreeMap<String, u64>> {
    with_http_session(t, "attack-60mb", |path| async move {
        vec![http_post(t, &path, json_rows(3_500_000), Framing::ContentLength).await]
    })
    .await
}

/// Eight sessions at once: the decode permits let four bodies be read and parsed at a time.
async fn parallel_json(t: &Target) -> Result<BTreeMap<String, u64>> {
    let ids: Vec<String> = (0..8).map(|i| format!("attack-parallel-{i}")).collect();
    for id in &ids {
        t.create(start(id, car_box()))
            .await
            .map_err(|c| Error::Server(format!("cannot create {id}: {c}")))?;
    }
    let body = json_rows(2_500_000);
    let posts = ids.iter().map(|id| {
        let path = format!("/v1/sessions/{id}/frames");
        let body = body.clone();
        async move { http_post(t, &path, body, Framing::ContentLength).await }
    });
    let answers = futures_util::future::join_all(posts).await;
    for id in &ids {
        let _ = t.close(id).await;
    }
    Ok(count(answers))
}

async fn chunked_body(t: &Target) -> Result<BTreeMap<String, u64>> {
    with_http_session(t, "attack-chunked", |path| async move {
        vec![http_post(t, &path, json_rows(3_500_000), Framing::Chunked).await]
    })
    .await
}

async fn oversized_grpc(t: &Target) -> Result<BTreeMap<String, u64>> {
    let id = "attack-4.8mb";
    t.create(start(id, car_box()))
        .await
        .map_err(|c| Error::Server(format!("cannot create {id}: {c}")))?;
    let answer = t.frame(id, frame(1, &small_cloud(300_000)), None).await;
    let _ = t.close(id).await;
    Ok(count([answer]))
}

/// What `TrackFrameRequest` looks like on the wire, with a session id that is not UTF-8.
#[derive(Clone, PartialEq, prost::Message)]
struct NotUtf8Request {
    #[prost(bytes = "vec", tag = "1")]
    session_id: Vec<u8>,
}

async fn unparsable_grpc(t: &Target) -> Result<BTreeMap<String, u64>> {
    let url = t.fleet.servers[0].url.clone();
    let channel = tonic::transport::Endpoint::from_shared(url.clone())
        .map_err(|e| Error::InvalidArgument(format!("{url} is not a URL: {e}")))?
        .connect()
        .await
        .map_err(|e| Error::Server(format!("cannot connect to {url}: {e}")))?;
    let mut raw = tonic::client::Grpc::new(channel);
    let path = axum::http::uri::PathAndQuery::from_static("/bevtrack.v1.Tracker/TrackFrame");
    let request = t.fleet.request(
        NotUtf8Request {
            session_id: vec![0xff, 0xfe, 0x00],
        },
        None,
    )?;
    let codec = tonic_prost::ProstCodec::<NotUtf8Request, proto::TrackResponse>::default();
    raw.ready()
        .await
        .map_err(|e| Error::Server(format!("the channel is not ready: {e}")))?;
    let answer = grpc(raw.unary(request, path, codec).await);
    Ok(count([answer]))
}

async fn flood(t: &Target, how_long: Duration) -> Result<BTreeMap<String, u64>> {
    let id = "attack-flood";
    t.create(start(id, car_box()))
        .await
        .map_err(|c| Error::Server(format!("cannot create {id}: {c}")))?;
    let cloud = Arc::new(small_cloud(500));
    let end = Instant::now() + how_long;
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    let mut calls = Vec::new();
    let mut seq = 0;
    while Instant::now() < end {
        tick.tick().await;
        seq += 1;
        let (t, cloud) = (t.clone(), cloud.clone());
        calls.push(tokio::spawn(async move {
            t.frame(id, frame(seq, &cloud), None).await
        }));
    }
    let mut answers = Vec::with_capacity(calls.len());
    for c in calls {
        answers.push(c.await.map_err(|e| format!("TASK: {e}")).and_then(|a| a));
    }
    let _ = t.close(id).await;
    Ok(count(answers))
}

/// Opens a Track stream that sends `messages` and then stays open while `hold` lives.
async fn open_stream(
    t: &Target,
    messages: Vec<proto::TrackRequest>,
) -> Result<(
    mpsc::Sender<proto::TrackRequest>,
    tonic::Streaming<proto::TrackResponse>,
)> {
    let (tx, rx) = mpsc::channel(messages.len().max(1) + 1);
    for m in messages {
        tx.send(m)
            .await
            .map_err(|_| Error::Server("the stream's sender closed".into()))?;
    }
    let request = t.fleet.request(ReceiverStream::new(rx), None)?;
    let response = t
        .client()
        .track(request)
        .await
        .map_err(|s| Error::Server(format!("cannot open a Track stream: {s}")))?;
    Ok((tx, response.into_inner()))
}

fn start_message(s: proto::Start) -> proto::TrackRequest {
    proto::TrackRequest {
        kind: Some(track_request::Kind::Start(s)),
    }
}

fn frame_message(f: proto::Frame) -> proto::TrackRequest {
    proto::TrackRequest {
        kind: Some(track_request::Kind::Frame(f)),
    }
}

async fn resume_race(t: &Target) -> Result<BTreeMap<String, u64>> {
    let id = "attack-resume";
    t.create(start(id, car_box()))
        .await
        .map_err(|c| Error::Server(format!("cannot create {id}: {c}")))?;
    let cloud = small_cloud(300);
    let race = (0..2).map(|_| {
        let cloud = cloud.clone();
        async move {
            let mut resume = start(id, car_box());
            resume.resume = true;
            let mut messages = vec![start_message(resume)];
            messages.extend((1..=10).map(|seq| frame_message(frame(seq, &cloud))));
            let (tx, mut rx) = open_stream(t, messages).await?;
            let mut answers = Vec::new();
            // The resume answer, then one per frame.
            for _ in 0..11 {
                match rx.message().await {
                    Ok(Some(r)) => answers.push(match r.error {
                        Some(e) => Err(grpc_code_name(tonic::Code::from(e.code)).to_string()),
                        None => Ok(()),
                    }),
                    Ok(None) => break,
                    Err(s) => {
                        answers.push(Err(code_of(&s)));
                        break;
                    }
                }
            }
            // The sender stays open: a half-closed stream ends (and closes) its session.
            Ok::<_, Error>((tx, answers))
        }
    });
    let mut answers = Vec::new();
    let mut open = Vec::new();
    for r in futures_util::future::join_all(race).await {
        let (tx, a) = r?;
        open.push(tx);
        answers.extend(a);
    }
    // Whatever the interleaving, the session applied each seq once, in order (a frame refused
    // for want of a place leaves the rest of that stream out of order: it may stop short of 10).
    let get = t.fleet.request(
        proto::GetSessionRequest {
            session_id: id.to_string(),
        },
        None,
    )?;
    let info = t
        .client()
        .get_session(get)
        .await
        .map_err(|s| Error::Server(s.to_string()))?;
    let (last_seq, frames) = (info.get_ref().last_seq, info.get_ref().frames);
    if last_seq != frames || last_seq > 10 || !answers.iter().any(|a| a.is_ok()) {
        answers.push(Err(format!(
            "WRONG_STATE (last_seq {last_seq}, frames {frames})"
        )));
    }
    drop(open);
    let _ = t.close(id).await;
    Ok(count(answers))
}

async fn hanging(t: &Target, n: usize) -> Result<BTreeMap<String, u64>> {
    let cloud = small_cloud(2000);
    let mut held = Vec::new();
    for i in 0..n {
        // Half the streams start a session and never read; the others also push frames.
        let mut messages = vec![start_message(start(&format!("attack-hang-{i}"), car_box()))];
        if i % 2 == 1 {
            messages.extend((1..=8).map(|seq| frame_message(frame(seq, &cloud))));
        }
        held.push(open_stream(t, messages).await?);
    }
    // Connections that send a request head one byte at a time and never finish it.
    let mut slow = Vec::new();
    for _ in 0..n {
        if let Ok(s) = tokio::net::TcpStream::connect(t.http).await {
            slow.push(s);
        }
    }
    let head = b"POST /v1/sessions HTTP/1.1\r\nHost: x\r\nContent-Length: 100";
    for byte in head.iter().take(20) {
        for s in &mut slow {
            let _ = s.write_all(&[*byte]).await;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    drop(held);
    drop(slow);
    // What counts is that the server still answers, and closes what the streams opened.
    let answers = (0..n).map(|i| format!("attack-hang-{i}"));
    let mut closed = Vec::new();
    for id in answers {
        match t.close(&id).await {
            // Streams that ended closed their session themselves.
            Err(code) if code == "NOT_FOUND" => closed.push(Ok(())),
            other => closed.push(other),
        }
    }
    Ok(count(closed))
}

async fn foreign_session(t: &Target, id: &str) -> Result<BTreeMap<String, u64>> {
    let get = t.fleet.request(
        proto::GetSessionRequest {
            session_id: id.to_string(),
        },
        None,
    )?;
    let mut resume = start(id, car_box());
    resume.resume = true;
    let (_tx, mut rx) = open_stream(t, vec![start_message(resume)]).await?;
    let resumed = match rx.message().await {
        Ok(_) => Ok(()),
        Err(s) => Err(code_of(&s)),
    };
    let answers = vec![
        grpc(t.client().get_session(get).await),
        t.frame(id, frame(1_000_000, &small_cloud(10)), None).await,
        resumed,
        t.close(id).await,
    ];
    Ok(count(answers))
}

async fn other_tenant_creates(t: &Target) -> Result<BTreeMap<String, u64>> {
    let id = "attack-other-tenant";
    let created = t.create(start(id, car_box())).await;
    let _ = t.close(id).await;
    Ok(count([created]))
}

async fn abandoned(t: &Target, n: usize) -> Result<BTreeMap<String, u64>> {
    let mut answers = Vec::with_capacity(n);
    for i in 0..n {
        answers.push(
            t.create(start(&format!("attack-abandoned-{i}"), car_box()))
                .await,
        );
    }
    Ok(count(answers))
}

/// A well-behaved client: one session streaming a synthetic car, a frame every `period`.
#[derive(Debug, Clone, Default)]
pub struct BystanderRun {
    pub latencies_ms: Vec<f64>,
    /// When each answered frame was sent.
    pub sent: Vec<Instant>,
    pub boxes: Vec<Box3>,
    /// In-band or stream errors (a bystander should see none).
    pub errors: Vec<String>,
}

impl BystanderRun {
    pub fn p99_ms(&self) -> f64 {
        self.p99_between(None, None)
    }

    /// The p99 of the frames sent in [from, to).
    pub fn p99_between(&self, from: Option<Instant>, to: Option<Instant>) -> f64 {
        let mut sorted: Vec<f64> = self
            .latencies_ms
            .iter()
            .zip(&self.sent)
            .filter(|(_, t)| from.is_none_or(|f| **t >= f) && to.is_none_or(|e| **t < e))
            .map(|(l, _)| *l)
            .collect();
        sorted.sort_by(f64::total_cmp);
        super::load::quantile(&sorted, 0.99)
    }
}

/// The bystander's scene: a car driving out and back, so a long run stays continuous.
struct Drive {
    first_box: Box3,
    frames: Vec<PointCloud>,
    order: Vec<usize>,
}

impl Drive {
    fn new() -> Drive {
        let seq = moving_object_sequence(&SceneSpec::default(), 17);
        let n = seq.frames.len();
        Drive {
            first_box: seq.boxes[0],
            order: (0..n).chain((1..n - 1).rev()).collect(),
            frames: seq.frames,
        }
    }

    fn frame(&self, i: usize) -> &PointCloud {
        &self.frames[self.order[i % self.order.len()]]
    }
}

/// Streams up to `frames` frames as session `id`, one every `period`, until `stop` turns true.
pub async fn bystander(
    t: Target,
    id: String,
    frames: usize,
    period: Duration,
    mut stop: Option<tokio::sync::watch::Receiver<bool>>,
) -> Result<BystanderRun> {
    let drive = Drive::new();
    let mut s = start(&id, drive.first_box);
    s.init_points = Some(packed(drive.frame(0)));
    s.seed = Some(5);
    let (tx, mut rx) = open_stream(&t, vec![start_message(s)]).await?;
    rx.message()
        .await
        .map_err(|e| Error::Server(format!("bystander {id}: start failed: {e}")))?;
    let mut run = BystanderRun::default();
    let mut tick = tokio::time::interval(period);
    for i in 1..=frames {
        tick.tick().await;
        if stop.as_mut().is_some_and(|s| *s.borrow_and_update()) {
            break;
        }
        let sent = Instant::now();
        tx.send(frame_message(frame(i as u64, drive.frame(i))))
            .await
            .map_err(|_| Error::Server(format!("bystander {id}: the stream closed")))?;
        match rx.message().await {
            Ok(Some(r)) => {
                run.latencies_ms.push(sent.elapsed().as_secs_f64() * 1e3);
                run.sent.push(sent);
                match (r.error, r.r#box) {
                    (None, Some(b)) => {
                        run.boxes
                            .push(Box3::new([b.x, b.y, b.z], [b.l, b.w, b.h], b.yaw))
                    }
                    (e, _) => run.errors.push(format!("frame {i}: {e:?}")),
                }
            }
            Ok(None) => {
                run.errors.push(format!("frame {i}: the stream ended"));
                break;
            }
            Err(s) => {
                run.errors.push(format!("frame {i}: {}", code_of(&s)));
                break;
            }
        }
    }
    drop(tx);
    Ok(run)
}

/// Closes every session the suite opened (the abandoned ones would otherwise hold their
/// slots until they idle out).
pub async fn clean_up(t: &Target) -> Result<usize> {
    let request = t.fleet.request(proto::ListSessionsRequest {}, None)?;
    let listed = t
        .client()
        .list_sessions(request)
        .await
        .map_err(|s| Error::Server(format!("cannot list sessions: {s}")))?;
    let mut closed = 0;
    for s in &listed.get_ref().sessions {
        if s.session_id.starts_with("attack-") && t.close(&s.session_id).await.is_ok() {
            closed += 1;
        }
    }
    Ok(closed)
}

/// Everything one attack run saw.
#[derive(Debug, Clone)]
pub struct AttackFigures {
    pub cases: Vec<CaseReport>,
    /// The bystander on the idle server, during the attack, and afterwards over exactly the
    /// frames it got through during the attack (the reference its boxes must equal).
    pub idle: BystanderRun,
    pub attacked: BystanderRun,
    pub reference: BystanderRun,
}

impl AttackFigures {
    /// The bystander's boxes under attack equal those of the same frames on a quiet server.
    pub fn boxes_match(&self) -> bool {
        !self.attacked.boxes.is_empty() && self.attacked.boxes == self.reference.boxes
    }
}

/// The bystander alone for `idle_frames`, then beside the whole suite, then again alone as
/// the reference for its boxes. The bystander is `bystander`'s tenant; when that differs from
/// the attacker's, the suite also tries the bystander's session. The suite runs on
/// `attack_on`, so a caller can give the attacker's client threads of their own (and its
/// `attacker` should have been connected there, where its connections' tasks then live).
pub async fn measure(
    attack_on: &tokio::runtime::Handle,
    attacker: &Target,
    bystander_target: &Target,
    scale: Scale,
    period: Duration,
    idle_frames: usize,
) -> Result<AttackFigures> {
    let b = bystander_target;
    let idle = bystander(
        b.clone(),
        "bystander-idle".into(),
        idle_frames,
        period,
        None,
    )
    .await?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let live = "bystander-attacked";
    let attacked = tokio::spawn(bystander(
        b.clone(),
        live.into(),
        usize::MAX,
        period,
        Some(stop_rx),
    ));
    // The bystander's session exists before the suite fills the session slots.
    tokio::time::sleep(period * 4).await;
    let other = (b.api_key != attacker.api_key).then(|| b.clone());
    let suite_target = attacker.clone();
    let suite = attack_on.spawn(async move {
        run_suite(&suite_target, other.as_ref().map(|t| (t, live)), scale).await
    });
    let cases = suite
        .await
        .map_err(|e| Error::Server(format!("the attack suite failed: {e}")));
    stop_tx.send_replace(true);
    let attacked = attacked
        .await
        .map_err(|e| Error::Server(format!("the bystander task failed: {e}")))??;
    let cases = cases??;
    clean_up(attacker).await?;
    let reference = bystander(
        b.clone(),
        "bystander-reference".into(),
        attacked.boxes.len(),
        period,
        None,
    )
    .await?;
    Ok(AttackFigures {
        cases,
        idle,
        attacked,
        reference,
    })
}
