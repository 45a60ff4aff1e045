//! `bevtrack bench failover`: two `bevtrack serve` children sharing a state store, N sessions
//! streaming synthetic cars to them, one child SIGKILLed mid-run; every session continues on
//! the other. Prints the frames answered of those sent, the boxes that differ from an
//! uninterrupted run, the resumes' round trips, and the survivor's snapshot size and write
//! time. Figures are printed, never asserted.

use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;

use super::bench_attack::{free_port, http_get, sample, wait_listening};
use crate::fleet::load::{LoadSequence, quantile};
use crate::fleet::{Access, Fleet, failover};

#[derive(Debug, clap::Args)]
pub struct FailoverArgs {
    /// The Redis (or Valkey) both servers keep their sessions in, e.g. redis://127.0.0.1:6379.
    #[arg(long, value_name = "URL")]
    pub state_store: String,
    /// Sessions streaming at once.
    #[arg(long, default_value_t = 16)]
    pub sessions: usize,
    /// Frames of each session (after its first).
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Frames answered, over all sessions, before one server is killed (default: a third).
    #[arg(long)]
    pub kill_after: Option<usize>,
    /// Extra `bevtrack serve` flags of both servers (after `--`).
    #[arg(last = true)]
    pub serve_args: Vec<String>,
}

/// A `bevtrack serve` child; killed when dropped.
struct Server {
    child: Arc<Mutex<Child>>,
    grpc: SocketAddr,
    http: SocketAddr,
}

impl Drop for Server {
    fn drop(&mut self) {
        let mut child = self.child.lock().unwrap_or_else(|e| e.into_inner());
        let _ = child.kill();
        let _ = child.wait();
    }
}

fn spawn_server(args: &FailoverArgs) -> anyhow::Result<Server> {
    let (grpc, http) = (free_port()?, free_port()?);
    let exe = std::env::current_exe().context("cannot find the bevtrack executable")?;
    let mut child = Command::new(exe)
        .arg("serve")
        .args(["--grpc-addr", &grpc.to_string()])
        .args(["--http-addr", &http.to_string()])
        .args(["--workers", "1", "--state-store", &args.state_store])
        .args(&args.serve_args)
        .env("BEVTRACK_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .context("cannot start `bevtrack serve`")?;
    wait_listening(&mut child, grpc)?;
    wait_listening(&mut child, http)?;
    Ok(Server {
        child: Arc::new(Mutex::new(child)),
        grpc,
        http,
    })
}

fn sequences(args: &FailoverArgs) -> Vec<LoadSequence> {
    (0..args.sessions)
        .map(|i| {
            let spec = crate::tracker::synthetic::SceneSpec {
                frames: args.frames + 1,
                ..Default::default()
            };
            let seq = crate::tracker::synthetic::moving_object_sequence(&spec, 100 + i as u64);
            LoadSequence {
                first_box: seq.boxes[0],
                frames: seq.frames,
            }
        })
        .collect()
}

pub fn run(args: &FailoverArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.sessions > 0 && args.frames > 1,
        "--sessions must be positive and --frames at least 2"
    );
    let kill_after = args.kill_after.unwrap_or(args.sessions * args.frames / 3);
    let servers = [spawn_server(args)?, spawn_server(args)?];
    let sequences = sequences(args);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let run_id = format!("{:08x}", rand::random::<u32>());
    let victim = servers[0].child.clone();
    let report = runtime.block_on(async {
        let urls: Vec<String> = servers
            .iter()
            .map(|s| format!("http://{}", s.grpc))
            .collect();
        let fleet = Fleet::connect(&urls, Access::default(), Duration::from_secs(120)).await?;
        let kill = move || {
            let mut child = victim.lock().unwrap_or_else(|e| e.into_inner());
            let _ = child.kill();
            let _ = child.wait();
        };
        anyhow::Ok(failover::run(&fleet, &sequences, &run_id, kill_after, kill).await?)
    })?;
    let metrics = runtime.block_on(http_get(servers[1].http, "/metrics"))?;
    let mut resumes = report.resume_ms.clone();
    resumes.sort_by(f64::total_cmp);
    println!(
        "failover: {} sessions × {} frames over 2 servers sharing {}; server 1 SIGKILLed after {kill_after} frames answered",
        report.sessions,
        args.frames,
        crate::server::store::redacted(&args.state_store)
    );
    println!(
        "frames answered {} of {} ({} lost); boxes different from the uninterrupted run: {}; {:.1} s",
        report.answered,
        report.frames,
        report.frames - report.answered,
        report.different,
        report.seconds
    );
    println!(
        "resumes {}: round trip p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms",
        resumes.len(),
        quantile(&resumes, 0.5),
        quantile(&resumes, 0.95),
        resumes.last().copied().unwrap_or(f64::NAN)
    );
    let mean = |name: &str| {
        let (sum, count) = (
            sample(&metrics, &format!("{name}_sum")),
            sample(&metrics, &format!("{name}_count")),
        );
        sum.zip(count)
            .filter(|(_, c)| *c > 0.0)
            .map_or(f64::NAN, |(s, c)| s / c)
    };
    println!(
        "survivor: takeover {:.2} ms mean (server side), snapshot {:.0} bytes mean, write {:.3} ms mean",
        1e3 * mean("bevtrack_takeover_seconds"),
        mean("bevtrack_snapshot_bytes"),
        1e3 * mean("bevtrack_snapshot_write_seconds")
    );
    Ok(())
}
