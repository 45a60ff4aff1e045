//! The live page in a real browser: Debian's headless Chromium loads `GET /` of a real server
//! on port 0 with API keys and live sessions, and the page must show the caller's session
//! (class, frames, frame rate, last score, a decoded thumbnail) and nothing of another tenant's.
//! The thumbnail endpoint keeps the keys and the ownership of every session endpoint.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::*;
use bevtrack::geometry::PointCloud;
use bevtrack::server::ServiceSettings;
use bevtrack::server::http::JsonSession;
use serde_json::{Value, json};

const KEY_A: &str = "alpha-page-key-0123456789";
const KEY_B: &str = "beta-page-key-9876543210";

fn rows(cloud: &PointCloud) -> Value {
    json!(cloud.points.iter().map(|p| p.to_vec()).collect::<Vec<_>>())
}

fn box_json(b: &bevtrack::geometry::Box3) -> Value {
    json!({"x": b.x, "y": b.y, "z": b.z, "l": b.l, "w": b.w, "h": b.h, "yaw": b.yaw})
}

/// The browser: `BEVTRACK_CHROMIUM`, else Debian's `chromium` (scripts/test.sh installs it).
fn chromium() -> String {
    std::env::var("BEVTRACK_CHROMIUM").unwrap_or_else(|_| "chromium".to_string())
}

/// Chromium's DOM of `url` after the page has had `budget_ms` of (virtual) time to run its
/// script and fetch its data; `screenshot` also saves what it drew.
fn browse(url: &str, budget_ms: u32, screenshot: Option<&Path>) -> String {
    let profile = tempfile::tempdir().expect("profile dir");
    let mut command = Command::new(chromium());
    command
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("--virtual-time-budget={budget_ms}"))
        .arg("--window-size=1000,420");
    match screenshot {
        Some(p) => command.arg(format!("--screenshot={}", p.display())),
        None => command.arg("--dump-dom"),
    };
    let mut child = command
        .arg(url)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| {
            panic!(
                "cannot start {} ({e}): apt-get install -y chromium",
                chromium()
            )
        });
    let started = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if started.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            panic!("chromium did not finish within 90 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().expect("output");
    assert!(out.status.success(), "chromium failed: {:?}", out.status);
    String::from_utf8_lossy(&out.stdout).into_owned()
}

async fn start_session(
    http: &reqwest::Client,
    server: &TestServer,
    key: &str,
    id: &str,
    frames: usize,
) -> JsonSession {
    let seq = car_sequence(5);
    let created = http
        .post(server.url("/v1/sessions"))
        .bearer_auth(key)
        .json(&json!({
            "session_id": id,
            "object_class": "Car",
            "init_box": box_json(&seq.boxes[0]),
            "init_points": rows(&seq.frames[0]),
            "seed": 5,
            "top_k": 4,
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(created.status(), 201);
    for (i, frame) in seq.frames.iter().enumerate().skip(1).take(frames) {
        let r = http
            .post(server.url(&format!("/v1/sessions/{id}/frames")))
            .bearer_auth(key)
            .json(&json!({"seq": i, "points": rows(frame)}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "frame {i}");
    }
    http.get(server.url(&format!("/v1/sessions/{id}")))
        .bearer_auth(key)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_page_shows_the_callers_sessions_in_a_real_browser() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.txt");
    std::fs::write(&keys, format!("alpha {KEY_A}\nbeta {KEY_B}\n")).unwrap();
    let server = TestServer::start(ServiceSettings {
        api_keys_file: Some(keys),
        ..test_settings()
    })
    .await;
    server.wait_ready().await;
    let http = reqwest::Client::new();
    let mine = start_session(&http, &server, KEY_A, "car-live", 4).await;
    start_session(&http, &server, KEY_B, "beta-secret", 1).await;
    assert_eq!(mine.frames, 4);
    assert!(mine.frame_rate_hz > 0.0, "{}", mine.frame_rate_hz);

    // The page is open and self-contained: no script, style or image from elsewhere.
    let page = http.get(server.url("/")).send().await.unwrap();
    assert_eq!(page.status(), 200);
    assert!(
        page.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    let html = page.text().await.unwrap();
    assert!(
        html.contains("<script>") && !html.contains("src=\"http") && !html.contains("href=\"http")
    );

    // The thumbnail: a PNG for its owner, missing for another tenant, refused without a key.
    let thumb = |key: Option<&'static str>, id: &str| {
        let mut r = http.get(server.url(&format!("/v1/sessions/{id}/thumbnail.png")));
        if let Some(k) = key {
            r = r.bearer_auth(k);
        }
        r.send()
    };
    let png = thumb(Some(KEY_A), "car-live").await.unwrap();
    assert_eq!(png.status(), 200);
    assert_eq!(png.headers()["content-type"], "image/png");
    let bytes = png.bytes().await.unwrap();
    let info = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    assert_eq!((info.info().width, info.info().height), (160, 160));
    assert_eq!(thumb(Some(KEY_B), "car-live").await.unwrap().status(), 404);
    assert_eq!(thumb(None, "car-live").await.unwrap().status(), 401);

    let base = server.url("/");
    let url = format!("{base}#key={KEY_A}");
    // The picture in docs/serving.md: BEVTRACK_PAGE_SCREENSHOT=docs/live-page.png.
    if let Ok(path) = std::env::var("BEVTRACK_PAGE_SCREENSHOT") {
        let url = url.clone();
        tokio::task::spawn_blocking(move || browse(&url, 5000, Some(Path::new(&path))))
            .await
            .unwrap();
    }
    let dom = tokio::task::spawn_blocking(move || browse(&url, 5000, None))
        .await
        .unwrap();
    let row = dom
        .split("<tr data-session=\"car-live\">")
        .nth(1)
        .unwrap_or_else(|| panic!("no row of car-live in the page:\n{dom}"));
    let row = row.split("</tr>").next().unwrap();
    let cells: Vec<&str> = row
        .split("<td")
        .skip(2)
        .map(|c| {
            c.split('>')
                .nth(1)
                .unwrap_or("")
                .split('<')
                .next()
                .unwrap_or("")
        })
        .collect();
    assert_eq!(cells[..3], ["car-live", "Car", "4"], "{row}");
    assert!(cells[3].ends_with(" Hz") && cells[3] != "0.0 Hz", "{row}");
    assert_eq!(cells[4], format!("{:.3}", mine.last_score), "{row}");
    assert!(
        row.contains("data-loaded=\"160\""),
        "the thumbnail did not load: {row}"
    );
    assert!(
        !dom.contains("beta-secret"),
        "another tenant's session is shown"
    );
    assert!(dom.contains("1 live session"), "{dom}");

    // Without a key the page asks for one and shows nothing.
    let dom = tokio::task::spawn_blocking(move || browse(&base, 3000, None))
        .await
        .unwrap();
    assert!(
        dom.contains("this server needs an API key") && !dom.contains("car-live"),
        "{dom}"
    );
    server.shutdown().await;
}
