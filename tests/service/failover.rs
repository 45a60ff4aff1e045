//! Sessions that survive their server (`serve --state-store`): a real redis-server, real
//! `bevtrack serve` processes sharing it, one killed with SIGKILL mid-stream and its sessions
//! continued on the other, frame for frame equal to uninterrupted runs; the old owner fenced
//! off after a takeover; corrupt and foreign snapshots; Redis down at start and lost while
//! serving. redis-server must be installed (scripts/test.sh installs it).

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bevtrack::geometry::Box3;
use bevtrack::server::proto::{self, tracker_client::TrackerClient};
use bevtrack::tracker::synthetic::{SceneSpec, Sequence, moving_object_sequence};
use prost::Message;
use tonic::Code;
use tonic::transport::Channel;

use crate::support::{
    TrackStream, frame_request, from_proto_box, metric, shared, start_message, start_request,
};

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn redis_server() -> PathBuf {
    ["/usr/bin/redis-server", "/usr/local/bin/redis-server"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .or_else(|| {
            std::env::var_os("PATH").and_then(|path| {
                std::env::split_paths(&path)
                    .map(|d| d.join("redis-server"))
                    .find(|p| p.exists())
            })
        })
        .expect("redis-server is not installed: the failover tests need it (scripts/test.sh installs it, or apt-get install redis-server)")
}

/// A real redis-server on a loopback port, without persistence, killed on drop.
struct Redis {
    child: Child,
    port: u16,
    _dir: tempfile::TempDir,
}

impl Redis {
    fn start() -> Redis {
        Redis::start_on(free_port())
    }

    fn start_on(port: u16) -> Redis {
        let dir = tempfile::tempdir().unwrap();
        let child = Command::new(redis_server())
            .args(["--port", &port.to_string(), "--bind", "127.0.0.1"])
            .args(["--save", "", "--appendonly", "no"])
            .arg("--dir")
            .arg(dir.path())
            .stdout(Stdio::null())
            .spawn()
            .expect("start redis-server");
        let redis = Redis {
            child,
            port,
            _dir: dir,
        };
        let deadline = Instant::now() + Duration::from_secs(10);
        while redis.try_connection().is_none() {
            assert!(
                Instant::now() < deadline,
                "redis-server never answered PING"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        redis
    }

    fn url(&self) -> String {
        format!("redis://127.0.0.1:{}/0", self.port)
    }

    fn try_connection(&self) -> Option<redis::Connection> {
        let mut c = redis::Client::open(self.url())
            .ok()?
            .get_connection()
            .ok()?;
        redis::cmd("PING").query::<String>(&mut c).ok()?;
        Some(c)
    }

    fn connection(&self) -> redis::Connection {
        self.try_connection().expect("redis answers")
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Redis {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A real `bevtrack serve` child on loopback ports; SIGKILLed on drop.
struct Serve {
    child: Child,
    grpc: u16,
    http: u16,
    log: tempfile::NamedTempFile,
}

fn serve_command(args: &[&str]) -> (Command, u16, u16, tempfile::NamedTempFile) {
    let (grpc, http) = (free_port(), free_port());
    let log = tempfile::NamedTempFile::new().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_bevtrack"));
    cmd.args(["serve", "--workers", "1"])
        .args(["--grpc-addr", &format!("127.0.0.1:{grpc}")])
        .args(["--http-addr", &format!("127.0.0.1:{http}")])
        .args(args)
        .env("BEVTRACK_LOG", "info,ort=warn")
        .stdout(Stdio::null())
        .stderr(log.reopen().unwrap());
    (cmd, grpc, http, log)
}

impl Serve {
    async fn start(args: &[&str]) -> Serve {
        let (mut cmd, grpc, http, log) = serve_command(args);
        let mut s = Serve {
            child: cmd.spawn().expect("start bevtrack serve"),
            grpc,
            http,
            log,
        };
        s.wait_ready().await;
        s
    }

    async fn with_store(redis: &Redis) -> Serve {
        Serve::start(&["--state-store", &redis.url()]).await
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }

    async fn wait_ready(&mut self) {
        let http = reqwest::Client::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!("bevtrack serve exited ({status}):\n{}", self.log());
            }
            if let Ok(r) = http.get(self.url("/readyz")).send().await
                && r.status() == 200
            {
                return;
            }
            assert!(Instant::now() < deadline, "never ready:\n{}", self.log());
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn url(&self, path: &str) -> String {
        format!("http://127.0.0.1:{}{path}", self.http)
    }

    async fn client(&self) -> TrackerClient<Channel> {
        TrackerClient::connect(format!("http://127.0.0.1:{}", self.grpc))
            .await
            .expect("connect")
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20)
    }

    async fn get(&self, path: &str) -> String {
        reqwest::get(self.url(path))
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }

    fn kill(&mut self) {
        self.child.kill().expect("SIGKILL");
        let _ = self.child.wait();
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn nginx() -> PathBuf {
    ["/usr/sbin/nginx", "/usr/local/sbin/nginx", "/usr/bin/nginx"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .expect("nginx is not installed: the load-balancer test needs it (scripts/test.sh installs it, or apt-get install nginx)")
}

/// A real nginx on a loopback port running deploy/nginx/bevtrack-grpc.conf over `backends`:
/// gRPC balanced by a consistent hash of `x-session-id`, a backend that refuses connections
/// skipped.
struct Nginx {
    child: Child,
    port: u16,
    dir: tempfile::TempDir,
}

impl Nginx {
    fn start(backends: &[u16]) -> Nginx {
        let dir = tempfile::tempdir().unwrap();
        let port = free_port();
        let root = dir.path().display().to_string();
        // The shipped balancer, its upstreams and port replaced by the test's.
        let shipped = std::fs::read_to_string(
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("deploy/nginx/bevtrack-grpc.conf"),
        )
        .unwrap();
        let mut site = String::new();
        let mut upstreams = backends.iter();
        for line in shipped.lines() {
            let t = line.trim_start();
            if t.starts_with("server bevtrack-") {
                if let Some(p) = upstreams.next() {
                    site += &line.replace(
                        t.split_whitespace().nth(1).unwrap(),
                        &format!("127.0.0.1:{p}"),
                    );
                    site.push('\n');
                }
            } else if t.starts_with("listen 50051") {
                site += &line.replace("listen 50051", &format!("listen 127.0.0.1:{port}"));
                site.push('\n');
            } else {
                site += line;
                site.push('\n');
            }
        }
        assert!(
            upstreams.next().is_none(),
            "the shipped file has fewer upstreams than the test"
        );
        // SAFETY: geteuid only reads the process's user id.
        let user = if unsafe { libc::geteuid() } == 0 {
            "user root;"
        } else {
            ""
        };
        let conf = format!(
            "{user}\nworker_processes 1;\ndaemon off;\npid {root}/nginx.pid;\nerror_log {root}/error.log warn;\nevents {{ worker_connections 256; }}\nhttp {{\n  access_log off;\n  client_body_temp_path {root}/body;\n  proxy_temp_path {root}/proxy;\n  fastcgi_temp_path {root}/fastcgi;\n  uwsgi_temp_path {root}/uwsgi;\n  scgi_temp_path {root}/scgi;\n{site}}}\n"
        );
        std::fs::write(dir.path().join("nginx.conf"), conf).unwrap();
        let child = Command::new(nginx())
            .arg("-p")
            .arg(dir.path())
            .arg("-c")
            .arg(dir.path().join("nginx.conf"))
            .arg("-e")
            .arg(dir.path().join("error.log"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start nginx");
        let n = Nginx { child, port, dir };
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "nginx never listened:\n{}",
                n.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        n
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("error.log")).unwrap_or_default()
    }
}

impl Drop for Nginx {
    /// SIGTERM, so the master stops its workers (killed outright, it would leave them running).
    fn drop(&mut self) {
        // SAFETY: kill only sends a signal to the nginx master this test started.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn scene() -> Sequence {
    let spec = SceneSpec {
        frames: 16,
        yaw_rate_deg: 4.0,
        ground_points: 1500,
        clutter_boxes: 6,
        ..SceneSpec::default()
    };
    moving_object_sequence(&spec, 21)
}

/// The learned default, and a particle filter with the Chamfer scorer (a generator whose
/// state and RNG the snapshot must carry).
fn start_for(id: &str, variant: &str, seq: &Sequence) -> proto::Start {
    let mut start = start_message(id, &seq.boxes[0], &seq.frames[0], 5);
    if variant == "particle" {
        start.search = Some("particle".into());
        start.scorer = Some("chamfer".into());
        start.candidates = Some(64);
    }
    start
}

fn resume(id: &str) -> proto::TrackRequest {
    start_request(proto::Start {
        session_id: id.to_string(),
        resume: true,
        ..Default::default()
    })
}

fn bits(b: &Box3) -> [u64; 7] {
    [b.x, b.y, b.z, b.l, b.w, b.h, b.yaw].map(f64::to_bits)
}

/// Frames `from..to` of `seq` on an open stream: each answer's (seq, box).
async fn frames(s: &mut TrackStream, seq: &Sequence, from: usize, to: usize) -> Vec<(u64, Box3)> {
    let mut out = Vec::new();
    for i in from..to {
        let r = s.ok(frame_request(i as u64, &seq.frames[i])).await;
        out.push((r.seq, from_proto_box(r.r#box.as_ref().unwrap())));
    }
    out
}

#[tokio::test]
async fn sessions_of_a_killed_server_continue_on_another_exactly() {
    let _cores = shared().await;
    let redis = Redis::start();
    let mut a = Serve::with_store(&redis).await;
    let b = Serve::with_store(&redis).await;
    let seq = scene();
    let n = seq.frames.len();
    let cut = 7;
    // A's streams stay open until A is killed: a stream the client ends closes its session.
    let mut open_on_a = Vec::new();
    for variant in ["learned", "particle"] {
        // The uninterrupted run, on the server that will take over.
        let mut s = TrackStream::open(&mut b.client().await).await;
        s.ok(start_request(start_for(
            &format!("ref-{variant}"),
            variant,
            &seq,
        )))
        .await;
        let reference = frames(&mut s, &seq, 1, n).await;
        // The same track begun on A.
        let id = format!("moved-{variant}");
        let mut s = TrackStream::open(&mut a.client().await).await;
        s.ok(start_request(start_for(&id, variant, &seq))).await;
        let before = frames(&mut s, &seq, 1, cut + 1).await;
        assert_eq!(before, reference[..cut], "{variant}: A's first frames");
        open_on_a.push(s);
    }
    a.kill();
    for variant in ["learned", "particle"] {
        let mut s = TrackStream::open(&mut b.client().await).await;
        let mut r = TrackStream::open(&mut b.client().await).await;
        r.ok(start_request(start_for(
            &format!("ref2-{variant}"),
            variant,
            &seq,
        )))
        .await;
        let reference = frames(&mut r, &seq, 1, n).await;
        // The last answered frame's snapshot is written after its answer: A may have died
        // before it landed, and then the session resumes one frame earlier.
        let resumed = s.ok(resume(&format!("moved-{variant}"))).await;
        let stored = resumed.seq as usize;
        assert!(
            stored == cut || stored + 1 == cut,
            "{variant}: resumed at seq {stored}, A answered {cut}"
        );
        let last = from_proto_box(resumed.r#box.as_ref().unwrap());
        assert_eq!(
            bits(&last),
            bits(&reference[stored - 1].1),
            "{variant}: the replayed answer"
        );
        let after = frames(&mut s, &seq, stored + 1, n).await;
        for ((seq_a, box_a), (seq_r, box_r)) in after.iter().zip(&reference[stored..]) {
            assert_eq!(seq_a, seq_r);
            assert_eq!(
                bits(box_a),
                bits(box_r),
                "{variant}: frame {seq_a} after the takeover"
            );
        }
    }
    let m = b.get("/metrics").await;
    assert_eq!(metric(&m, "bevtrack_sessions_taken_over_total"), 2.0, "{m}");
    let takeover_ms = 1e3 * metric(&m, "bevtrack_takeover_seconds_sum") / 2.0;
    let bytes =
        metric(&m, "bevtrack_snapshot_bytes_sum") / metric(&m, "bevtrack_snapshot_bytes_count");
    eprintln!("takeover {takeover_ms:.1} ms mean over 2; snapshot {bytes:.0} bytes mean");
}

/// A multi-target session's targets: the server's default (learned) tracker, a particle filter
/// with its own settings, and one that joins at frame 3.
fn multi_targets(seq: &Sequence) -> Vec<proto::Target> {
    let mut particle = crate::targets::target("particle", &seq.boxes[0], 6);
    particle.search = Some("particle".into());
    particle.scorer = Some("chamfer".into());
    particle.candidates = Some(64);
    vec![
        crate::targets::target("learned", &seq.boxes[0], 5),
        particle,
    ]
}

/// Frames `from..to` of a multi-target session: each answer's (seq, target, box).
async fn multi_frames(
    s: &mut TrackStream,
    seq: &Sequence,
    from: usize,
    to: usize,
) -> Vec<(u64, String, [u64; 7])> {
    let mut out = Vec::new();
    for i in from..to {
        let add = if i == 3 {
            vec![crate::targets::target("late", &seq.boxes[3], 7)]
        } else {
            Vec::new()
        };
        let r = s
            .ok(crate::targets::frame_with(
                i as u64,
                &seq.frames[i],
                add,
                &[],
            ))
            .await;
        for t in &r.targets {
            let b = crate::targets::line_box(&r, &t.target_id);
            out.push((r.seq, t.target_id.clone(), bits(&b)));
        }
    }
    out
}

#[tokio::test]
async fn a_multi_target_session_of_a_killed_server_continues_on_another_exactly() {
    let _cores = shared().await;
    let redis = Redis::start();
    let mut a = Serve::with_store(&redis).await;
    let b = Serve::with_store(&redis).await;
    let seq = scene();
    let (n, cut) = (seq.frames.len(), 6);
    let start = |id: &str| crate::targets::multi_start(id, &seq.frames[0], multi_targets(&seq));
    let mut r = TrackStream::open(&mut b.client().await).await;
    r.ok(start_request(start("ref"))).await;
    let reference = multi_frames(&mut r, &seq, 1, n).await;
    let mut on_a = TrackStream::open(&mut a.client().await).await;
    on_a.ok(start_request(start("moved"))).await;
    let before = multi_frames(&mut on_a, &seq, 1, cut + 1).await;
    assert_eq!(before[..], reference[..before.len()], "A's first frames");
    a.kill();
    let mut s = TrackStream::open(&mut b.client().await).await;
    let resumed = s.ok(resume("moved")).await;
    let stored = resumed.seq;
    assert!(
        stored as usize == cut || stored as usize + 1 == cut,
        "resumed at seq {stored}, A answered {cut}"
    );
    let replayed: Vec<(u64, String, [u64; 7])> = resumed
        .targets
        .iter()
        .map(|t| {
            let b = crate::targets::line_box(&resumed, &t.target_id);
            (stored, t.target_id.clone(), bits(&b))
        })
        .collect();
    let at = |q: u64| -> Vec<_> { reference.iter().filter(|r| r.0 == q).cloned().collect() };
    assert_eq!(replayed, at(stored), "the replayed answer, every target");
    let after = multi_frames(&mut s, &seq, stored as usize + 1, n).await;
    let expected: Vec<_> = reference.iter().filter(|r| r.0 > stored).cloned().collect();
    assert_eq!(after.len(), expected.len());
    for (got, want) in after.iter().zip(&expected) {
        assert_eq!(
            got, want,
            "frame {} target {} after the takeover",
            want.0, want.1
        );
    }
    let m = b.get("/metrics").await;
    let bytes =
        metric(&m, "bevtrack_snapshot_bytes_sum") / metric(&m, "bevtrack_snapshot_bytes_count");
    eprintln!("multi-target snapshot {bytes:.0} bytes mean (three targets)");
}

#[tokio::test]
async fn the_old_owner_stops_once_another_server_takes_the_session() {
    let _cores = shared().await;
    let redis = Redis::start();
    let a = Serve::with_store(&redis).await;
    let b = Serve::with_store(&redis).await;
    let seq = scene();
    let mut on_a = TrackStream::open(&mut a.client().await).await;
    on_a.ok(start_request(start_for("fenced", "particle", &seq)))
        .await;
    frames(&mut on_a, &seq, 1, 4).await;
    // A Start without resume for an id the store holds is refused on the other server too.
    let mut dup = TrackStream::open(&mut b.client().await).await;
    let refused = dup
        .call(start_request(start_for("fenced", "particle", &seq)))
        .await
        .expect_err("the id is taken");
    assert_eq!(refused.code(), Code::AlreadyExists, "{refused:?}");
    assert!(
        refused.message().contains("another server"),
        "{}",
        refused.message()
    );

    let mut on_b = TrackStream::open(&mut b.client().await).await;
    assert_eq!(on_b.ok(resume("fenced")).await.seq, 3);
    // A learns at its next write: that frame is answered (the same box B gives it, and never
    // stored), the one after it is refused.
    let last_on_a = on_a.ok(frame_request(4, &seq.frames[4])).await;
    let stale = on_a
        .call(frame_request(5, &seq.frames[5]))
        .await
        .expect_err("the old owner no longer applies frames");
    assert_eq!(stale.code(), Code::FailedPrecondition, "{stale:?}");
    assert!(
        stale.message().contains("moved to another server"),
        "{}",
        stale.message()
    );
    let on_b_frames = frames(&mut on_b, &seq, 4, 6).await;
    assert_eq!(on_b_frames.last().unwrap().0, 5);
    assert_eq!(
        bits(&on_b_frames[0].1),
        bits(&from_proto_box(last_on_a.r#box.as_ref().unwrap())),
        "frame 4 by A and by B"
    );
    let m = a.get("/metrics").await;
    assert_eq!(
        metric(&m, "bevtrack_snapshot_writes_total{result=\"moved\"}"),
        1.0
    );
    assert_eq!(metric(&m, "bevtrack_sessions_active"), 0.0, "{m}");
    // A session closed on its owner leaves the store.
    on_b.tx
        .send(proto::TrackRequest {
            kind: Some(proto::track_request::Kind::End(proto::End {})),
        })
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let exists: bool = redis::cmd("EXISTS")
            .arg("bevtrack:session:fenced")
            .query(&mut redis.connection())
            .unwrap();
        if !exists {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the closed session's record stayed"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test]
async fn corrupt_foreign_and_future_snapshots_fail_only_their_session() {
    let _cores = shared().await;
    let redis = Redis::start();
    let b = Serve::with_store(&redis).await;
    let mut c = redis.connection();
    let future = bevtrack::server::snapshot::SessionRecord {
        version: 99,
        session_id: "future".into(),
        ..Default::default()
    };
    for (id, owner, snap) in [
        ("broken", "anonymous", b"not a snapshot at all".to_vec()),
        ("future", "anonymous", future.encode_to_vec()),
        ("theirs", "tenant-b", b"whatever".to_vec()),
    ] {
        let () = redis::cmd("HSET")
            .arg(format!("bevtrack:session:{id}"))
            .arg("gen")
            .arg(1)
            .arg("owner")
            .arg(owner)
            .arg("snap")
            .arg(snap)
            .query(&mut c)
            .map(|_: i64| ())
            .unwrap();
    }
    let mut client = b.client().await;
    let resumed = |id: &'static str| {
        let mut client = client.clone();
        async move {
            let mut s = TrackStream::open(&mut client).await;
            s.call(resume(id)).await.expect_err("not resumable")
        }
    };
    let broken = resumed("broken").await;
    assert_eq!(broken.code(), Code::DataLoss, "{broken:?}");
    assert!(
        broken.message().contains("\"broken\""),
        "{}",
        broken.message()
    );
    let future = resumed("future").await;
    assert_eq!(future.code(), Code::FailedPrecondition, "{future:?}");
    assert!(
        future.message().contains("format version 99"),
        "{}",
        future.message()
    );
    let theirs = resumed("theirs").await;
    assert_eq!(
        theirs.code(),
        Code::NotFound,
        "another tenant's session: {theirs:?}"
    );
    // A frame for the corrupt session by REST is the same error, and the server goes on.
    let rest = reqwest::Client::new()
        .post(b.url("/v1/sessions/broken/frames"))
        .json(&serde_json::json!({"seq": 1, "points": [[1.0, 2.0, 0.0, 0.1]]}))
        .send()
        .await
        .unwrap();
    assert_eq!(rest.status(), 500);
    assert!(rest.text().await.unwrap().contains("DATA_LOSS"));
    let seq = scene();
    let mut s = TrackStream::open(&mut client).await;
    s.ok(start_request(start_for("fine", "particle", &seq)))
        .await;
    assert_eq!(frames(&mut s, &seq, 1, 3).await.len(), 2);
}

#[tokio::test]
async fn redis_down_at_start_is_an_error_or_memory_only_by_flag() {
    let _cores = shared().await;
    let nobody = format!("redis://127.0.0.1:{}", free_port());
    let (mut cmd, _, _, log) = serve_command(&["--state-store", &nobody]);
    let status = cmd.status().unwrap();
    let text = std::fs::read_to_string(log.path()).unwrap();
    assert!(!status.success(), "{text}");
    assert!(
        text.contains("--state-store") && text.contains("cannot connect"),
        "{text}"
    );
    let s = Serve::start(&["--state-store", &nobody, "--state-store-optional"]).await;
    assert!(s.log().contains("serving memory-only"), "{}", s.log());
    let seq = scene();
    let mut t = TrackStream::open(&mut s.client().await).await;
    t.ok(start_request(start_for("memory", "particle", &seq)))
        .await;
    assert_eq!(frames(&mut t, &seq, 1, 3).await.len(), 2);
}

#[tokio::test]
async fn frames_flow_while_redis_is_lost_and_snapshots_resume_when_it_is_back() {
    let _cores = shared().await;
    let mut redis = Redis::start();
    let port = redis.port;
    let a = Serve::with_store(&redis).await;
    let seq = scene();
    let mut s = TrackStream::open(&mut a.client().await).await;
    s.ok(start_request(start_for("weather", "particle", &seq)))
        .await;
    frames(&mut s, &seq, 1, 3).await;
    redis.stop();
    frames(&mut s, &seq, 3, 6).await;
    let m = a.get("/metrics").await;
    assert_eq!(metric(&m, "bevtrack_state_store_up"), 0.0, "{m}");
    assert!(metric(&m, "bevtrack_snapshot_writes_total{result=\"failed\"}") >= 1.0);
    assert!(a.get("/readyz").await.contains("state store unreachable"));
    let back = Redis::start_on(port);
    let mut next = 6;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        frames(&mut s, &seq, next, next + 1).await;
        next += 1;
        if metric(&a.get("/metrics").await, "bevtrack_state_store_up") == 1.0 {
            break;
        }
        assert!(
            Instant::now() < deadline && next < seq.frames.len(),
            "the store never came back"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let stored: Option<u64> = redis::cmd("HGET")
        .arg("bevtrack:session:weather")
        .arg("gen")
        .query(&mut back.connection())
        .unwrap();
    assert_eq!(stored, Some(1), "the session is saved again");
    assert_eq!(a.get("/readyz").await, "ready\n");
}

/// Evaluates a 3 × 40-frame data set locally and through `address` (the two `servers`, or a
/// balancer in front of them) with `settings`, SIGKILLs the first server that has tracked a
/// few frames mid-run, and checks that the fleet's records and summary equal the local ones
/// and that the survivor took sessions over. `log` adds context to a failure.
async fn evaluate_through_a_kill(
    servers: &mut [Serve; 2],
    address: &str,
    settings: &[&str],
    log: &dyn Fn() -> String,
) {
    use crate::fleet_eval::{bevtrack, eval_args, records, summary, write_dataset_of};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    write_dataset_of(&data, 40);
    let local = dir.path().join("local");
    // How the fleet groups its sessions is the fleet run's alone.
    let local_settings: Vec<&str> = settings
        .iter()
        .filter(|s| **s != "--group-by-scene")
        .copied()
        .collect();
    let out = tokio::task::spawn_blocking({
        let args = eval_args(&data, &local, &local_settings);
        move || bevtrack(&args)
    })
    .await
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let fleet = dir.path().join("fleet");
    let mut remote = settings.to_vec();
    remote.extend_from_slice(&["--server", address, "--concurrency", "3"]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(eval_args(&data, &fleet, &remote))
        .env("BEVTRACK_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let killed = 'kill: loop {
        for (i, s) in servers.iter().enumerate() {
            let m = s.get("/metrics").await;
            if metric(&m, "bevtrack_frames_total{outcome=\"ok\"}") >= 5.0 {
                break 'kill i;
            }
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the evaluation ended before a server was killed"
        );
        assert!(
            Instant::now() < deadline,
            "no server tracked any frame:\n{}",
            log()
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    };
    servers[killed].kill();
    let out = tokio::task::spawn_blocking(move || child.wait_with_output())
        .await
        .unwrap()
        .unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        log()
    );
    let m = servers[1 - killed].get("/metrics").await;
    assert!(
        metric(&m, "bevtrack_sessions_taken_over_total") >= 1.0,
        "{m}"
    );
    assert_eq!(
        records(&local),
        records(&fleet),
        "fleet records after the failover"
    );
    assert_eq!(summary(&local), summary(&fleet));
}

/// [`evaluate_through_a_kill`] against two servers sharing a Redis, both listed to the client.
async fn evaluate_over_two_through_a_kill(settings: &[&str]) {
    let redis = Redis::start();
    let mut servers = [
        Serve::with_store(&redis).await,
        Serve::with_store(&redis).await,
    ];
    let urls = servers
        .iter()
        .map(|s| format!("http://127.0.0.1:{}", s.grpc))
        .collect::<Vec<_>>()
        .join(",");
    evaluate_through_a_kill(&mut servers, &urls, settings, &String::new).await;
}

/// `eval --server A,B`: the streams of the killed server resume on the other one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_eval_resumes_a_killed_servers_streams_and_equals_the_local_evaluator() {
    let _cores = shared().await;
    let settings = [
        "--search",
        "particle",
        "--candidates",
        "32",
        "--best-proposal",
    ];
    evaluate_over_two_through_a_kill(&settings).await;
}

/// `eval --server A,B --group-by-scene`: the scene's multi-target session resumes on the
/// other server and the records are still the local evaluator's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_eval_by_scene_resumes_a_killed_servers_scene_and_equals_the_local_evaluator() {
    let _cores = shared().await;
    let settings = [
        "--search",
        "kalman",
        "--candidates",
        "32",
        "--best-proposal",
        "--group-by-scene",
    ];
    evaluate_over_two_through_a_kill(&settings).await;
}

/// The fleet's real shape: two servers behind nginx hashing on `x-session-id`, one of them
/// killed mid-evaluation; the client reconnects through the same address, nginx sends it to
/// the survivor, which takes the session over from the store.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn behind_a_load_balancer_the_client_reconnects_to_the_survivor() {
    let _cores = shared().await;
    let redis = Redis::start();
    let mut servers = [
        Serve::with_store(&redis).await,
        Serve::with_store(&redis).await,
    ];
    let lb = Nginx::start(&[servers[0].grpc, servers[1].grpc]);
    let address = format!("http://127.0.0.1:{}", lb.port);
    let settings = ["--search", "kalman", "--candidates", "32"];
    evaluate_through_a_kill(&mut servers, &address, &settings, &|| lb.log()).await;
}

#[tokio::test]
async fn a_drained_server_leaves_its_sessions_at_their_last_answered_frame() {
    let _cores = shared().await;
    let redis = Redis::start();
    let mut a = Serve::with_store(&redis).await;
    let b = Serve::with_store(&redis).await;
    let seq = scene();
    let mut on_a = TrackStream::open(&mut a.client().await).await;
    on_a.ok(start_request(start_for("drained", "particle", &seq)))
        .await;
    frames(&mut on_a, &seq, 1, 6).await;
    // SAFETY: kill only sends a signal to the child this test started.
    let sent = unsafe { libc::kill(a.child.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(sent, 0);
    let ended = on_a
        .rx
        .message()
        .await
        .expect_err("the drain ends the stream");
    assert_eq!(ended.code(), Code::Unavailable, "{ended:?}");
    let status = tokio::task::spawn_blocking(move || {
        let status = a.child.wait();
        (a, status)
    })
    .await
    .unwrap()
    .1
    .unwrap();
    assert!(status.success(), "a drained server exits cleanly: {status}");
    let mut on_b = TrackStream::open(&mut b.client().await).await;
    assert_eq!(on_b.ok(resume("drained")).await.seq, 5);
}
