//! A tenant's share of the workers: while another tenant is active, a tenant that floods the
//! server is given at most ceil(workers / active tenants) of them; alone, it gets them all.
//! Read from the server's own counts in `/metrics`, not from timings.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use bevtrack::server::ServiceSettings;
use bevtrack::server::proto::{self, tracker_client::TrackerClient};
use bevtrack::server::share::ACTIVE_WINDOW;
use tonic::transport::Channel;

use crate::support::*;

const FLOOD_KEY: &str = "flood-0123456789abcdef";
const QUIET_KEY: &str = "quiet-fedcba9876543210";
const WORKERS: usize = 4;
const FLOOD_SESSIONS: usize = 8;

use super::security::with_key;

async fn create(client: &mut TrackerClient<Channel>, key: &str, id: &str) {
    let start = start_message(id, &tiny_box(), &tiny_cloud(), 1);
    client
        .create_session(with_key(
            key,
            proto::CreateSessionRequest { start: Some(start) },
        ))
        .await
        .unwrap();
}

/// Sends frames of session `id` one after another until `stop`; returns how many were stepped.
async fn flood(mut client: TrackerClient<Channel>, id: String, stop: Arc<AtomicBool>) -> u64 {
    let mut seq = 1;
    while !stop.load(Ordering::Relaxed) {
        let request = with_key(FLOOD_KEY, frame_unary(&id, seq, &tiny_cloud()));
        client.track_frame(request).await.unwrap();
        seq += 1;
    }
    seq - 1
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_tenant_gets_only_its_share_of_the_workers_while_another_is_active() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.txt");
    std::fs::write(&keys, format!("flood {FLOOD_KEY}\nquiet {QUIET_KEY}\n")).unwrap();
    let settings = ServiceSettings {
        api_keys_file: Some(keys),
        workers: Some(WORKERS),
        ..test_settings()
    };
    // Steps that sleep: the workers stay busy without taking the cores from other tests.
    let backend = SlowBackend::new(Duration::from_millis(15), true);
    let server = TestServer::start_with(settings, Arc::new(backend)).await;
    server.wait_ready().await;
    let mut client = server.client().await;
    for i in 0..FLOOD_SESSIONS {
        create(&mut client, FLOOD_KEY, &format!("flood-{i}")).await;
    }
    create(&mut client, QUIET_KEY, "quiet").await;
    // The server's own warm-up frames must stop counting as another tenant's.
    tokio::time::sleep(ACTIVE_WINDOW * 2).await;

    // Alone, the flood (two frames per worker) is never held back.
    let stop = Arc::new(AtomicBool::new(false));
    let floods: Vec<_> = (0..FLOOD_SESSIONS)
        .map(|i| tokio::spawn(flood(client.clone(), format!("flood-{i}"), stop.clone())))
        .collect();
    tokio::time::sleep(Duration::from_millis(400)).await;
    let alone = server.metrics_text().await;
    assert_eq!(metric(&alone, "bevtrack_share_deferrals_total"), 0.0);

    // Beside a tenant streaming a frame every 10 ms, it holds at most half of the workers.
    for seq in 1..=30 {
        let request = with_key(QUIET_KEY, frame_unary("quiet", seq, &tiny_cloud()));
        client.track_frame(request).await.unwrap();
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    stop.store(true, Ordering::Relaxed);
    let mut flood_frames = 0;
    for f in floods {
        flood_frames += f.await.unwrap();
    }
    let text = server.metrics_text().await;
    let peak = metric(
        &text,
        "bevtrack_tenant_workers_shared_peak{tenant=\"flood\"}",
    );
    let cap = WORKERS.div_ceil(2) as f64;
    assert!(
        peak >= 1.0 && peak <= cap,
        "the flood held {peak} workers at once beside another tenant (its share: {cap})"
    );
    assert_eq!(
        metric(
            &text,
            "bevtrack_tenant_workers_shared_peak{tenant=\"quiet\"}"
        ),
        1.0
    );
    assert!(
        metric(&text, "bevtrack_share_deferrals_total") > 0.0,
        "a worker was never kept back for the quiet tenant ({flood_frames} flood frames)"
    );
    // A worker lowers its tenant's gauge after it has answered, so the last flood frame's
    // worker may still count for a moment after the client has its answer.
    let mut busy = f64::NAN;
    for _ in 0..200 {
        let text = server.metrics_text().await;
        busy = metric(&text, "bevtrack_tenant_workers_busy{tenant=\"flood\"}");
        if busy == 0.0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(
        busy, 0.0,
        "the flood's workers never went back to 0 after it stopped"
    );
    server.shutdown().await;
}
