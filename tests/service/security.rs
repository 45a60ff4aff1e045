//! Security: TLS on both listeners, tenants from a keys file (ownership, listing, SIGHUP
//! reload of the real binary) and per-tenant quotas.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use bevtrack::server::ServiceSettings;
use bevtrack::server::proto::{self, tracker_client::TrackerClient};
use serde_json::json;
use tonic::Code;
use tonic::transport::{Channel, ClientTlsConfig};

use crate::support::*;

const KEY_A: &str = "alpha-0123456789abcdef";
const KEY_B: &str = "beta-fedcba9876543210";

fn create(id: &str) -> proto::CreateSessionRequest {
    proto::CreateSessionRequest {
        start: Some(start_message(id, &tiny_box(), &tiny_cloud(), 1)),
    }
}

/// `message` carrying `authorization: Bearer key`.
pub(crate) fn with_key<T>(key: &str, message: T) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request
        .metadata_mut()
        .insert("authorization", format!("Bearer {key}").parse().unwrap());
    request
}

fn keys_file(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("keys.txt");
    std::fs::write(&path, text).unwrap();
    path
}

fn with_keys(path: PathBuf) -> ServiceSettings {
    ServiceSettings {
        api_keys_file: Some(path),
        ..test_settings()
    }
}

async fn list_ids(client: &mut TrackerClient<Channel>, key: &str) -> Vec<String> {
    let list = client
        .list_sessions(with_key(key, proto::ListSessionsRequest {}))
        .await
        .unwrap()
        .into_inner();
    list.sessions.into_iter().map(|s| s.session_id).collect()
}

async fn rest_list_ids(http: &reqwest::Client, server: &TestServer, key: &str) -> Vec<String> {
    let body: serde_json::Value = http
        .get(server.url("/v1/sessions"))
        .bearer_auth(key)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    body["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["session_id"].as_str().unwrap().to_string())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn another_tenants_session_is_not_found_anywhere() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let keys = keys_file(
        dir.path(),
        &format!("# two tenants\nalpha {KEY_A}\n\nbeta {KEY_B}\n"),
    );
    let server = TestServer::start(with_keys(keys)).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    let http = reqwest::Client::new();

    client
        .create_session(with_key(KEY_A, create("a-1")))
        .await
        .unwrap();
    let created = http
        .post(server.url("/v1/sessions"))
        .bearer_auth(KEY_A)
        .json(&json!({
            "session_id": "a-2",
            "init_box": {"x": 10.0, "y": 0.0, "z": -0.9, "l": 4.0, "w": 1.7, "h": 1.5, "yaw": 0.0},
            "init_points": [[10.0, 0.0, -0.9], [10.5, 0.3, -0.5]],
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(created.status(), 201);

    // What a tenant hears about another's session is what it hears about a missing one.
    let missing = client
        .get_session(with_key(
            KEY_B,
            proto::GetSessionRequest {
                session_id: "nope".into(),
            },
        ))
        .await
        .unwrap_err();
    let as_missing = |status: tonic::Status, id: &str| {
        assert_eq!(status.code(), Code::NotFound, "{status:?}");
        assert_eq!(
            status.message(),
            missing.message().replace("\"nope\"", &format!("{id:?}")),
        );
    };
    let get = client
        .get_session(with_key(
            KEY_B,
            proto::GetSessionRequest {
                session_id: "a-1".into(),
            },
        ))
        .await
        .unwrap_err();
    as_missing(get, "a-1");
    let frame = client
        .track_frame(with_key(KEY_B, frame_unary("a-1", 1, &tiny_cloud())))
        .await
        .unwrap_err();
    as_missing(frame, "a-1");
    let close = client
        .close_session(with_key(
            KEY_B,
            proto::CloseSessionRequest {
                session_id: "a-2".into(),
            },
        ))
        .await
        .unwrap_err();
    as_missing(close, "a-2");

    // Resuming it on a stream ends the stream with the same NOT_FOUND.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut stream = client
        .track(with_key(
            KEY_B,
            tokio_stream::wrappers::ReceiverStream::new(rx),
        ))
        .await
        .unwrap()
        .into_inner();
    let mut resume = start_message("a-1", &tiny_box(), &tiny_cloud(), 1);
    resume.resume = true;
    tx.send(start_request(resume)).await.unwrap();
    as_missing(stream.message().await.unwrap_err(), "a-1");

    // REST: 404 for get, frames and delete.
    for (method, path, body) in [
        (reqwest::Method::GET, "/v1/sessions/a-1", None),
        (
            reqwest::Method::POST,
            "/v1/sessions/a-1/frames",
            Some(json!({"seq": 1, "points": [[10.0, 0.0, -0.9]]})),
        ),
        (reqwest::Method::DELETE, "/v1/sessions/a-2", None),
    ] {
        let mut request = http
            .request(method.clone(), server.url(path))
            .bearer_auth(KEY_B);
        if let Some(body) = body {
            request = request.json(&body);
        }
        let response = request.send().await.unwrap();
        assert_eq!(response.status(), 404, "{method} {path}");
        let body: serde_json::Value = response.json().await.unwrap();
        assert_eq!(body["error"]["code"], "NOT_FOUND", "{method} {path}");
    }

    // Each tenant lists only its own, over both transports.
    client
        .create_session(with_key(KEY_B, create("b-1")))
        .await
        .unwrap();
    assert_eq!(list_ids(&mut client, KEY_A).await, ["a-1", "a-2"]);
    assert_eq!(list_ids(&mut client, KEY_B).await, ["b-1"]);
    assert_eq!(rest_list_ids(&http, &server, KEY_A).await, ["a-1", "a-2"]);
    assert_eq!(rest_list_ids(&http, &server, KEY_B).await, ["b-1"]);

    // The owner still has everything: B's attempts changed nothing.
    let frame = client
        .track_frame(with_key(KEY_A, frame_unary("a-1", 1, &tiny_cloud())))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(frame.seq, 1);
    client
        .close_session(with_key(
            KEY_A,
            proto::CloseSessionRequest {
                session_id: "a-2".into(),
            },
        ))
        .await
        .unwrap();

    // A wrong or missing key is refused before any of this.
    let wrong = client
        .list_sessions(with_key(
            "not-a-key-of-anyone",
            proto::ListSessionsRequest {},
        ))
        .await
        .unwrap_err();
    assert_eq!(wrong.code(), Code::Unauthenticated);
    let none = client
        .list_sessions(proto::ListSessionsRequest {})
        .await
        .unwrap_err();
    assert_eq!(none.code(), Code::Unauthenticated);
    let denied = http
        .get(server.url("/v1/sessions"))
        .bearer_auth("not-a-key-of-anyone")
        .send()
        .await
        .unwrap();
    assert_eq!(denied.status(), 401);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tenant_at_its_session_quota_is_refused_while_others_go_on() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let keys = keys_file(
        dir.path(),
        &format!("alpha {KEY_A} sessions=2\nbeta {KEY_B}\n"),
    );
    let settings = ServiceSettings {
        max_sessions: 12,
        ..with_keys(keys)
    };
    let server = TestServer::start(settings).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    for id in ["a-1", "a-2"] {
        client
            .create_session(with_key(KEY_A, create(id)))
            .await
            .unwrap();
    }
    let refused = client
        .create_session(with_key(KEY_A, create("a-3")))
        .await
        .unwrap_err();
    assert_eq!(refused.code(), Code::ResourceExhausted);
    assert!(
        refused
            .message()
            .contains("tenant \"alpha\" holds its maximum of 2 sessions"),
        "{}",
        refused.message()
    );
    assert_eq!(refused.metadata().get("retry-after").unwrap(), "1");
    let http = reqwest::Client::new();
    let rest = http
        .post(server.url("/v1/sessions"))
        .bearer_auth(KEY_A)
        .json(&json!({
            "init_box": {"x": 10.0, "y": 0.0, "z": -0.9, "l": 4.0, "w": 1.7, "h": 1.5, "yaw": 0.0},
            "init_points": [[10.0, 0.0, -0.9]],
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(rest.status(), 429);
    assert_eq!(rest.headers()["retry-after"], "1");

    // The other tenant still gets its own share: a quarter of 12 by default.
    for id in ["b-1", "b-2", "b-3"] {
        client
            .create_session(with_key(KEY_B, create(id)))
            .await
            .unwrap();
    }
    let refused = client
        .create_session(with_key(KEY_B, create("b-4")))
        .await
        .unwrap_err();
    assert_eq!(refused.code(), Code::ResourceExhausted);
    assert!(
        refused.message().contains("a quarter of --max-sessions"),
        "{}",
        refused.message()
    );

    // Closing one frees a slot for its tenant.
    client
        .close_session(with_key(
            KEY_A,
            proto::CloseSessionRequest {
                session_id: "a-1".into(),
            },
        ))
        .await
        .unwrap();
    client
        .create_session(with_key(KEY_A, create("a-3")))
        .await
        .unwrap();
    let text = http
        .get(server.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert_eq!(
        metric(&text, "bevtrack_quota_rejected_total{quota=\"sessions\"}"),
        3.0
    );
    assert_eq!(metric(&text, "bevtrack_sessions_rejected_total"), 0.0);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_frame_rate_quota_refuses_beyond_its_rate_for_that_tenant_only() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let keys = keys_file(dir.path(), &format!("alpha {KEY_A} fps=2\nbeta {KEY_B}\n"));
    let server = TestServer::start_with(
        with_keys(keys),
        Arc::new(SlowBackend::new(Duration::ZERO, true)),
    )
    .await;
    server.wait_ready().await;
    let mut client = server.client().await;
    client
        .create_session(with_key(KEY_A, create("a")))
        .await
        .unwrap();
    client
        .create_session(with_key(KEY_B, create("b")))
        .await
        .unwrap();

    let started = Instant::now();
    let (mut seq, mut refused) = (1, 0);
    for _ in 0..10 {
        match client
            .track_frame(with_key(KEY_A, frame_unary("a", seq, &tiny_cloud())))
            .await
        {
            Ok(_) => seq += 1,
            Err(status) => {
                assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
                assert!(
                    status.message().contains("over its 2 frames per second"),
                    "{}",
                    status.message()
                );
                assert_eq!(status.metadata().get("retry-after").unwrap(), "1");
                refused += 1;
            }
        }
    }
    // The bucket holds 2 frames and refills 2 a second.
    let admitted = seq - 1;
    let allowed = 2 + (2.0 * started.elapsed().as_secs_f64()).ceil() as u64;
    assert!(
        refused > 0 && admitted <= allowed,
        "admitted {admitted} (allowed {allowed}), refused {refused}"
    );

    // The other tenant is not limited, and on a stream a refused frame is an in-band error.
    for s in 1..=10 {
        client
            .track_frame(with_key(KEY_B, frame_unary("b", s, &tiny_cloud())))
            .await
            .unwrap();
    }
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    let mut stream = client
        .track(with_key(
            KEY_A,
            tokio_stream::wrappers::ReceiverStream::new(rx),
        ))
        .await
        .unwrap()
        .into_inner();
    let mut resume = start_message("a", &tiny_box(), &tiny_cloud(), 1);
    resume.resume = true;
    tx.send(start_request(resume)).await.unwrap();
    stream.message().await.unwrap().unwrap();
    let mut in_band = None;
    for _ in 0..10 {
        tx.send(frame_request(seq, &tiny_cloud())).await.unwrap();
        let r = stream.message().await.unwrap().unwrap();
        match r.error {
            None => seq += 1,
            Some(e) => {
                in_band = Some(e);
                break;
            }
        }
    }
    let e = in_band.expect("no frame of the stream was refused");
    assert_eq!(e.code, Code::ResourceExhausted as i32, "{e:?}");

    // A second later the bucket has room again.
    tokio::time::sleep(Duration::from_millis(1100)).await;
    client
        .track_frame(with_key(KEY_A, frame_unary("a", seq, &tiny_cloud())))
        .await
        .unwrap();
    drop(tx);
    let text = server.metrics_text().await;
    assert!(
        metric(
            &text,
            "bevtrack_quota_rejected_total{quota=\"frames_per_second\"}"
        ) >= (refused + 1) as f64
    );
    server.shutdown().await;
}

/// A self-signed certificate for `localhost` and 127.0.0.1: (cert.pem, key.pem, the PEM).
fn self_signed(dir: &Path) -> (PathBuf, PathBuf, String) {
    let certified =
        rcgen::generate_simple_self_signed(vec!["localhost".to_string(), "127.0.0.1".to_string()])
            .unwrap();
    let pem = certified.cert.pem();
    let cert = dir.join("cert.pem");
    let key = dir.join("key.pem");
    std::fs::write(&cert, &pem).unwrap();
    std::fs::write(&key, certified.signing_key.serialize_pem()).unwrap();
    (cert, key, pem)
}

async fn tls_channel(addr: SocketAddr, ca_pem: &str) -> Result<Channel, tonic::transport::Error> {
    let tls = ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(ca_pem))
        .domain_name("localhost");
    Channel::from_shared(format!("https://{addr}"))
        .unwrap()
        .tls_config(tls)?
        .connect()
        .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_both_listeners_and_plaintext_is_refused() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let (cert, key, pem) = self_signed(dir.path());
    let settings = ServiceSettings {
        tls_cert: Some(cert),
        tls_key: Some(key),
        api_key: Some("s3cret".into()),
        ..test_settings()
    };
    let server = TestServer::start(settings).await;
    let https = reqwest::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(pem.as_bytes()).unwrap())
        .resolve("localhost", server.http)
        // A new connection per request: each one goes through the accept loop.
        .pool_max_idle_per_host(0)
        .build()
        .unwrap();
    let url = |path: &str| format!("https://localhost:{}{path}", server.http.port());
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Ok(r) = https.get(url("/readyz")).send().await
            && r.status() == 200
        {
            break;
        }
        assert!(Instant::now() < deadline, "never ready over HTTPS");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    // A client that connects and says nothing holds up only its own connection: the others
    // get through well before its handshake times out.
    let silent = tokio::net::TcpStream::connect(server.http).await.unwrap();
    let silent_grpc = tokio::net::TcpStream::connect(server.grpc).await.unwrap();
    let prompt = Duration::from_secs(5);
    assert!(prompt < bevtrack::server::tls::HANDSHAKE_TIMEOUT);
    let channel = tokio::time::timeout(prompt, tls_channel(server.grpc, &pem))
        .await
        .expect("a silent client stalled the gRPC listener")
        .unwrap();
    let ready = tokio::time::timeout(prompt, https.get(url("/readyz")).send())
        .await
        .expect("a silent client stalled the HTTP listener")
        .unwrap();
    assert_eq!(ready.status(), 200);
    let mut client = TrackerClient::new(channel);
    client
        .create_session(with_key("s3cret", create("over-tls")))
        .await
        .unwrap();
    let frame = client
        .track_frame(with_key(
            "s3cret",
            frame_unary("over-tls", 1, &tiny_cloud()),
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(frame.seq, 1);
    let session: serde_json::Value = https
        .get(url("/v1/sessions/over-tls"))
        .bearer_auth("s3cret")
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(session["last_seq"], 1);

    // Plaintext reaches neither listener.
    assert!(
        reqwest::get(server.url("/readyz")).await.is_err(),
        "plaintext HTTP was answered"
    );
    let plaintext = match Channel::from_shared(format!("http://{}", server.grpc))
        .unwrap()
        .connect()
        .await
    {
        Err(_) => true,
        Ok(channel) => TrackerClient::new(channel)
            .list_sessions(with_key("s3cret", proto::ListSessionsRequest {}))
            .await
            .is_err(),
    };
    assert!(plaintext, "plaintext gRPC was answered");
    // A certificate the client does not trust fails the handshake.
    let elsewhere = dir.path().join("untrusted");
    std::fs::create_dir(&elsewhere).unwrap();
    let (_, _, other) = self_signed(&elsewhere);
    let untrusted = match tls_channel(server.grpc, &other).await {
        Err(_) => true,
        Ok(channel) => TrackerClient::new(channel)
            .list_sessions(with_key("s3cret", proto::ListSessionsRequest {}))
            .await
            .is_err(),
    };
    assert!(untrusted, "a client trusting another CA got through");

    // The drain works over TLS as over plaintext.
    drop((silent, silent_grpc));
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_tls_files_stop_the_start_naming_flag_and_file() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let (cert, key, _) = self_signed(dir.path());
    let other_dir = dir.path().join("other");
    std::fs::create_dir(&other_dir).unwrap();
    let (_, other_key, _) = self_signed(&other_dir);
    let garbage = dir.path().join("garbage.pem");
    std::fs::write(&garbage, "not a certificate\n").unwrap();
    let missing = dir.path().join("missing.pem");
    let shown = |p: &Path| p.display().to_string();
    let cases = [
        (
            Some(&missing),
            Some(&key),
            vec![
                "--tls-cert".to_string(),
                shown(&missing),
                "cannot read it".to_string(),
            ],
        ),
        (
            Some(&garbage),
            Some(&key),
            vec![
                "--tls-cert".to_string(),
                shown(&garbage),
                "holds no `BEGIN CERTIFICATE` block".to_string(),
            ],
        ),
        (
            Some(&cert),
            Some(&cert),
            vec![
                "--tls-key".to_string(),
                shown(&cert),
                "holds no PEM private key".to_string(),
            ],
        ),
        (
            Some(&cert),
            Some(&other_key),
            vec![
                shown(&other_key),
                "is the key the certificate's?".to_string(),
            ],
        ),
        (
            Some(&cert),
            None,
            vec!["--tls-cert is set but --tls-key is not".to_string()],
        ),
        (
            None,
            Some(&key),
            vec!["--tls-key is set but --tls-cert is not".to_string()],
        ),
    ];
    for (cert_file, key_file, wants) in cases {
        let settings = ServiceSettings {
            tls_cert: cert_file.cloned(),
            tls_key: key_file.cloned(),
            ..test_settings()
        };
        let mut server = TestServer::start(settings).await;
        let e = server
            .join()
            .await
            .expect_err("the server started with bad TLS files")
            .to_string();
        for want in wants {
            assert!(
                e.contains(&want),
                "{cert_file:?} {key_file:?}: {want:?} not in {e}"
            );
        }
    }
    // A bad keys file is refused the same way, naming file and line.
    let keys = keys_file(dir.path(), &format!("alpha {KEY_A}\nbeta\n"));
    let mut server = TestServer::start(with_keys(keys.clone())).await;
    let e = server
        .join()
        .await
        .expect_err("a bad keys file")
        .to_string();
    assert!(
        e.contains(&format!("{}:2: tenant \"beta\" has no key", keys.display())),
        "{e}"
    );
}

/// The real binary, killed when dropped; its stderr lines arrive on `lines`.
struct Serve {
    child: std::process::Child,
    lines: std::sync::mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl Serve {
    fn spawn(keys: &Path) -> Serve {
        use std::io::BufRead;
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_bevtrack"))
            .args([
                "--log-format",
                "json",
                "serve",
                "--search",
                "kalman",
                "--scorer",
                "chamfer",
                "--candidates",
                "147",
                "--workers",
                "1",
                "--grpc-addr",
                "127.0.0.1:0",
                "--http-addr",
                "127.0.0.1:0",
                "--api-keys-file",
            ])
            .arg(keys)
            .env("BEVTRACK_LOG", "info")
            .stderr(std::process::Stdio::piped())
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("run the bevtrack binary");
        let stderr = child.stderr.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Serve {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Waits (at most 20 s) for a log line whose message contains `text`.
    fn wait_for(&mut self, text: &str) -> serde_json::Value {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = self
                .lines
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("no log line {text:?} in\n{}", self.seen.join("\n")));
            self.seen.push(line.clone());
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
                && v["fields"]["message"]
                    .as_str()
                    .is_some_and(|m| m.contains(text))
            {
                return v;
            }
        }
    }

    fn signal(&self, name: &str) {
        let status = std::process::Command::new("kill")
            .args([&format!("-{name}"), &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success(), "kill -{name}");
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Replaces the keys file whole, as a secret store does, so a reload never reads half of it.
fn replace_keys(path: &Path, text: &str) {
    let next = path.with_extension("next");
    std::fs::write(&next, text).unwrap();
    std::fs::rename(&next, path).unwrap();
}

#[cfg(unix)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_reloads_the_keys_file_and_a_broken_one_keeps_the_old_keys() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let keys = keys_file(dir.path(), &format!("alpha {KEY_A}\n"));
    let mut serve = Serve::spawn(&keys);
    let serving = serve.wait_for("serving");
    let http: SocketAddr = serving["fields"]["http_addr"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    serve.wait_for("ready");
    let client = reqwest::Client::new();
    let status = |key: &'static str| {
        let request = client
            .get(format!("http://{http}/v1/sessions"))
            .bearer_auth(key)
            .send();
        async move { request.await.unwrap().status().as_u16() }
    };
    assert_eq!(status(KEY_A).await, 200);
    assert_eq!(status(KEY_B).await, 401);

    replace_keys(&keys, &format!("beta {KEY_B}\n"));
    serve.signal("HUP");
    let reloaded = serve.wait_for("API keys reloaded");
    assert_eq!(reloaded["fields"]["tenants"], 1);
    assert_eq!(status(KEY_B).await, 200);
    assert_eq!(status(KEY_A).await, 401);

    replace_keys(&keys, "beta\n");
    serve.signal("HUP");
    let kept = serve.wait_for("API keys not reloaded");
    assert!(
        kept["fields"]["error"]
            .as_str()
            .is_some_and(|e| e.contains(":1: tenant \"beta\" has no key")),
        "{kept}"
    );
    assert_eq!(status(KEY_B).await, 200);
    assert_eq!(status(KEY_A).await, 401);

    serve.signal("TERM");
    serve.wait_for("server stopped");
    let exit = serve.child.wait().unwrap();
    assert!(exit.success(), "{exit:?}");
    let log = serve.seen.join("\n");
    assert!(
        !log.contains(KEY_A) && !log.contains(KEY_B),
        "a key was logged"
    );
}

/// What `eval --server` and `bench load` connect with: https:// with the server's CA works, and
/// each way of getting it wrong is named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_clients_reach_a_tls_server_through_its_ca() {
    use bevtrack::fleet::{Access, Fleet};
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let (cert, key, _) = self_signed(dir.path());
    let settings = ServiceSettings {
        tls_cert: Some(cert.clone()),
        tls_key: Some(key.clone()),
        api_key: Some("s3cret".into()),
        ..test_settings()
    };
    let server = TestServer::start(settings).await;
    let https = vec![format!("https://localhost:{}", server.grpc.port())];
    let timeout = Duration::from_secs(20);
    let access = |tls_ca: Option<PathBuf>| Access {
        api_key: Some("s3cret".into()),
        tls_ca,
    };

    let fleet = Fleet::connect(&https, access(Some(cert.clone())), timeout)
        .await
        .unwrap();
    let listed = fleet
        .route("any")
        .client
        .clone()
        .list_sessions(fleet.request(proto::ListSessionsRequest {}, None).unwrap())
        .await;
    assert!(listed.is_ok(), "{listed:?}");

    let failure = |r: bevtrack::Result<Fleet>| match r {
        Ok(_) => panic!("connected"),
        Err(e) => e.to_string(),
    };
    let untrusted = failure(Fleet::connect(&https, access(None), Duration::from_secs(5)).await);
    assert!(untrusted.contains("certificate"), "{untrusted}");
    let plaintext = vec![format!("http://{}", server.grpc)];
    let mixed = failure(Fleet::connect(&plaintext, access(Some(cert)), timeout).await);
    assert!(mixed.contains("is plaintext; write https://"), "{mixed}");
    let not_pem =
        failure(Fleet::connect(&https, access(Some(key.with_extension("x"))), timeout).await);
    assert!(
        not_pem.contains("--tls-ca") && not_pem.contains("cannot read"),
        "{not_pem}"
    );
    std::fs::write(&key, "garbage").unwrap();
    let garbage = failure(Fleet::connect(&https, access(Some(key)), timeout).await);
    assert!(garbage.contains("not a PEM certificate"), "{garbage}");
    server.shutdown().await;
}
