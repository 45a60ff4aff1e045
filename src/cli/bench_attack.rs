//! `bevtrack bench attack`: the adversarial suite (`fleet::attack`) against a real
//! `bevtrack serve` child process, so the server's memory is its own: peak (VmHWM) and resident
//! memory after the suite and after it settles, each case's answers, and a bystander tenant's
//! latency idle and under attack. Figures are printed, never asserted.

use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::Context;

use super::bench::proc_status_mib;
use crate::fleet::attack::{AttackFigures, BystanderRun, Scale, Target, measure};
use crate::fleet::{Access, Fleet};

#[derive(Debug, clap::Args)]
pub struct AttackArgs {
    /// Frames the bystander sends on the idle server before the attack.
    #[arg(long, default_value_t = 100)]
    pub idle_frames: usize,
    /// The bystander's frame period (ms).
    #[arg(long, default_value_t = 50)]
    pub period_ms: u64,
    /// Sessions the attacker creates and abandons.
    #[arg(long, default_value_t = Scale::FULL.abandoned_sessions)]
    pub abandoned: usize,
    /// Seconds the server idles after the suite before its memory is read again; past the
    /// default 30 s session idle timeout, so the abandoned sessions have been evicted.
    #[arg(long, default_value_t = 40)]
    pub settle_s: u64,
    /// Nice value (0–19) of the attacker's client threads. A hostile client runs on its own
    /// machine; on a small one shared with the server, at 0 its own CPU (encoding 10,000
    /// requests) would count as the server's unfairness towards the bystander.
    #[arg(long, default_value_t = 19, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub attacker_nice: i32,
    /// Extra `bevtrack serve` flags (after `--`); the defaults otherwise.
    #[arg(last = true)]
    pub serve_args: Vec<String>,
}

const ATTACKER_KEY: &str = "attacker-key-0123456789";
const BYSTANDER_KEY: &str = "bystander-key-0123456789";

pub(super) fn free_port() -> anyhow::Result<SocketAddr> {
    let l = TcpListener::bind("127.0.0.1:0").context("cannot bind a loopback port")?;
    Ok(l.local_addr()?)
}

/// The server child; killed when dropped.
struct Server {
    child: Child,
    keys: PathBuf,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.keys);
    }
}

fn spawn_server(args: &AttackArgs, grpc: SocketAddr, http: SocketAddr) -> anyhow::Result<Server> {
    let keys = std::env::temp_dir().join(format!("bevtrack-attack-keys-{}", std::process::id()));
    std::fs::write(
        &keys,
        format!("attacker {ATTACKER_KEY}\nbystander {BYSTANDER_KEY}\n"),
    )
    .with_context(|| format!("cannot write {}", keys.display()))?;
    let exe = std::env::current_exe().context("cannot find the bevtrack executable")?;
    let child = Command::new(exe)
        .arg("serve")
        .args([
            "--grpc-addr",
            &grpc.to_string(),
            "--http-addr",
            &http.to_string(),
        ])
        .arg("--api-keys-file")
        .arg(&keys)
        .args(&args.serve_args)
        .env("BEVTRACK_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .context("cannot start `bevtrack serve`")?;
    Ok(Server { child, keys })
}

async fn target(grpc: SocketAddr, http: SocketAddr, key: &str) -> anyhow::Result<Target> {
    let fleet = Fleet::connect(
        &[format!("http://{grpc}")],
        Access::key(Some(key.to_string())),
        Duration::from_secs(120),
    )
    .await?;
    Ok(Target {
        fleet,
        http,
        api_key: Some(key.to_string()),
        learned: false,
    })
}

/// A plain HTTP GET of `path`: the answer with its headers.
pub(super) async fn http_get(http: SocketAddr, path: &str) -> anyhow::Result<String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(http).await?;
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes())
        .await?;
    let mut text = String::new();
    s.read_to_string(&mut text).await?;
    Ok(text)
}

/// The value of one Prometheus sample `name` (with its labels, if any) in `text`.
pub(super) fn sample(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
}

/// Whether the server runs the learned models, from `/v1/models`.
async fn serves_learned(http: SocketAddr) -> anyhow::Result<bool> {
    Ok(http_get(http, "/v1/models")
        .await?
        .contains("\"onnxruntime\""))
}

/// Waits until the `bevtrack serve` child listens on `addr` (it loads its models first), or
/// says why not.
pub(super) fn wait_listening(child: &mut Child, addr: SocketAddr) -> anyhow::Result<()> {
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    while std::net::TcpStream::connect(addr).is_err() {
        if let Some(status) = child.try_wait()? {
            anyhow::bail!("`bevtrack serve` exited before listening ({status})");
        }
        anyhow::ensure!(
            std::time::Instant::now() < deadline,
            "`bevtrack serve` is not listening on {addr} after 120 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

pub fn run(args: &AttackArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.period_ms > 0, "--period-ms must be positive");
    let (grpc, http) = (free_port()?, free_port()?);
    let mut server = spawn_server(args, grpc, http)?;
    wait_listening(&mut server.child, grpc)?;
    wait_listening(&mut server.child, http)?;
    let pid = server.child.id().to_string();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let scale = Scale {
        abandoned_sessions: args.abandoned,
        ..Scale::FULL
    };
    let attack_runtime = attacker_runtime(args.attacker_nice)?;
    let attack_on = attack_runtime.handle().clone();
    let period = Duration::from_millis(args.period_ms);
    let (figures, ready_mib, after_mib, settled_mib) = runtime.block_on(async {
        let mut attacker = attack_on
            .spawn(target(grpc, http, ATTACKER_KEY))
            .await
            .context("the attacker's client did not start")??;
        let mut bystander = target(grpc, http, BYSTANDER_KEY).await?;
        let learned = serves_learned(http).await?;
        attacker.learned = learned;
        bystander.learned = learned;
        let ready = proc_status_mib(&pid, "VmRSS");
        let figures = measure(
            &attack_on,
            &attacker,
            &bystander,
            scale,
            period,
            args.idle_frames,
        )
        .await?;
        let after = proc_status_mib(&pid, "VmRSS");
        tokio::time::sleep(Duration::from_secs(args.settle_s)).await;
        let settled = proc_status_mib(&pid, "VmRSS");
        anyhow::Ok((figures, ready, after, settled))
    })?;
    let peak_mib = proc_status_mib(&pid, "VmHWM");
    print_figures(
        &figures,
        [ready_mib, peak_mib, after_mib, settled_mib],
        args.settle_s,
    );
    drop(server);
    Ok(())
}

/// The attacker's own threads, at `nice` (the nice value is per thread on Linux).
fn attacker_runtime(nice: i32) -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("attacker")
        .on_thread_start(move || lower_this_thread(nice))
        .enable_all()
        .build()
        .context("cannot start the attacker's tokio runtime")
}

fn lower_this_thread(nice: i32) {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority on the calling thread's own id changes only its scheduling weight.
    unsafe {
        let tid = libc::gettid() as libc::id_t;
        if libc::setpriority(libc::PRIO_PROCESS, tid, nice) != 0 {
            tracing::warn!(nice, "cannot lower the attacker's thread priority");
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

fn mib(v: Option<f64>) -> String {
    v.map_or("?".to_string(), |v| format!("{v:.0} MiB"))
}

fn latency(run: &BystanderRun) -> String {
    let mut sorted = run.latencies_ms.clone();
    sorted.sort_by(f64::total_cmp);
    format!(
        "{} frames, p50 {:.1} ms, p99 {:.1} ms, {} errors",
        sorted.len(),
        crate::fleet::load::quantile(&sorted, 0.5),
        run.p99_ms(),
        run.errors.len()
    )
}

fn print_figures(
    f: &AttackFigures,
    [ready, peak, after, settled]: [Option<f64>; 4],
    settle_s: u64,
) {
    println!("| case | answers | allowed | passed | s | bystander p99 (ms) |");
    println!("|---|---|---|---|---|---|");
    for (i, c) in f.cases.iter().enumerate() {
        let seen: Vec<String> = c.seen.iter().map(|(k, n)| format!("{k} ×{n}")).collect();
        let end = f.cases.get(i + 1).map(|n| n.began);
        println!(
            "| {} | {} | {} | {} | {:.1} | {:.0} |",
            c.name,
            seen.join(", "),
            c.expected.join(", "),
            if c.passed() { "yes" } else { "NO" },
            c.seconds,
            f.attacked.p99_between(Some(c.began), end)
        );
    }
    let passed = f.cases.iter().filter(|c| c.passed()).count();
    println!("\ncases passed: {passed} of {}", f.cases.len());
    println!(
        "server resident memory: ready {}, peak (VmHWM) {}, after the suite {}, after {settle_s} s idle {}",
        mib(ready),
        mib(peak),
        mib(after),
        mib(settled)
    );
    println!("bystander idle:         {}", latency(&f.idle));
    println!("bystander under attack: {}", latency(&f.attacked));
    println!(
        "bystander p99 under attack / idle: {:.2}×; boxes equal to a quiet server's: {}",
        f.attacked.p99_ms() / f.idle.p99_ms(),
        if f.boxes_match() { "yes" } else { "NO" }
    );
}
