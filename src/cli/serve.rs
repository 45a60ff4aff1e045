//! `bevtrack serve`: the tracking service (gRPC + HTTP) until SIGTERM or Ctrl-C.

use anyhow::Context;

use crate::config::Config;
use crate::server::{ServerConfig, ServiceSettings};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// gRPC listen address (HOST:PORT).
    #[arg(long, default_value = "0.0.0.0:50051", env = "BEVTRACK_GRPC_ADDR")]
    pub grpc_addr: String,
    /// HTTP listen address (HOST:PORT): REST, health, metrics.
    #[arg(long, default_value = "0.0.0.0:8080", env = "BEVTRACK_HTTP_ADDR")]
    pub http_addr: String,
    #[command(flatten)]
    pub settings: ServiceSettings,
}

pub fn run(args: Args, config: &Config) -> anyhow::Result<()> {
    args.settings.validate()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("bevtrack-rt")
        .build()
        .context("cannot start the tokio runtime")?;
    let result = runtime.block_on(async {
        let grpc = tokio::net::TcpListener::bind(&args.grpc_addr)
            .await
            .with_context(|| format!("cannot listen on --grpc-addr {}", args.grpc_addr))?;
        let http = tokio::net::TcpListener::bind(&args.http_addr)
            .await
            .with_context(|| format!("cannot listen on --http-addr {}", args.http_addr))?;
        let server_config = ServerConfig {
            settings: args.settings,
            app: config.clone(),
        };
        crate::server::run(server_config, grpc, http, shutdown_signal()).await?;
        anyhow::Ok(())
    });
    // `run` has kept to the grace period; do not wait on whatever it left behind.
    runtime.shutdown_timeout(std::time::Duration::from_millis(100));
    result
}

/// Resolves on Ctrl-C or SIGTERM (Kubernetes' stop signal).
async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %e, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("Ctrl-C: shutting down"),
        _ = terminate => tracing::info!("SIGTERM: shutting down"),
    }
}
