//! TLS for both listeners (`--tls-cert`, `--tls-key`): rustls with the ring provider.
//!
//! Each connection's handshake runs in a task of its own under a deadline, so a slow or silent
//! client holds up only its own connection, never the accept loop or the other clients.

use std::io;
use std::net::SocketAddr;
use std::path::Path;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls;
use tokio_rustls::rustls::pki_types::pem::{self, PemObject};
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::server::TlsStream;
use tonic::transport::server::Connected;

use super::config::ServiceSettings;

/// A client that has not finished its handshake by then is dropped.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Handshakes in flight on one listener; beyond this, new connections wait in the kernel's
/// backlog instead of each taking a task and its buffers.
pub const MAX_HANDSHAKES: usize = 1024;

/// The loaded certificate and key, one acceptor per listener (they differ in ALPN).
#[derive(Clone)]
pub struct TlsConfig {
    grpc: TlsAcceptor,
    http: TlsAcceptor,
}

fn invalid(message: String) -> crate::Error {
    crate::Error::InvalidArgument(message)
}

fn read_pem(flag: &str, path: &Path) -> crate::Result<Vec<u8>> {
    std::fs::read(path)
        .map_err(|e| invalid(format!("{flag} {}: cannot read it: {e}", path.display())))
}

fn server_config(
    certs: Vec<CertificateDer<'static>>,
    key: PrivateKeyDer<'static>,
    alpn: &[&[u8]],
) -> Result<rustls::ServerConfig, rustls::Error> {
    // Deprecated in rustls for lacking post-quantum key exchange, which only the aws-lc-rs
    // provider has; aws-lc-rs needs cmake and a C toolchain this build does without.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(certs, key)?;
    config.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    Ok(config)
}

impl TlsConfig {
    /// `None` when neither flag is set ([`ServiceSettings::validate`] refuses one alone).
    pub fn from_settings(settings: &ServiceSettings) -> crate::Result<Option<TlsConfig>> {
        match (&settings.tls_cert, &settings.tls_key) {
            (Some(cert), Some(key)) => TlsConfig::load(cert, key).map(Some),
            _ => Ok(None),
        }
    }

    /// Reads a PEM certificate chain and its private key; every error names the flag and the
    /// file.
    pub fn load(cert: &Path, key: &Path) -> crate::Result<TlsConfig> {
        let cert_pem = read_pem("--tls-cert", cert)?;
        let certs = CertificateDer::pem_slice_iter(&cert_pem)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| {
                invalid(format!(
                    "--tls-cert {}: not a PEM certificate chain: {e}",
                    cert.display()
                ))
            })?;
        if certs.is_empty() {
            return Err(invalid(format!(
                "--tls-cert {}: holds no `BEGIN CERTIFICATE` block; give the server's certificate chain in PEM",
                cert.display()
            )));
        }
        let key_pem = read_pem("--tls-key", key)?;
        let private_key = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| match e {
            pem::Error::NoItemsFound => invalid(format!(
                "--tls-key {}: holds no PEM private key (`BEGIN PRIVATE KEY`, `BEGIN RSA PRIVATE KEY` or `BEGIN EC PRIVATE KEY`)",
                key.display()
            )),
            other => invalid(format!(
                "--tls-key {}: not a PEM private key: {other}",
                key.display()
            )),
        })?;
        let mismatch = |e: rustls::Error| {
            invalid(format!(
                "--tls-cert {} with --tls-key {}: {e} (is the key the certificate's?)",
                cert.display(),
                key.display()
            ))
        };
        // gRPC is HTTP/2 only; the HTTP listener speaks HTTP/1.1 (axum is built without h2).
        let grpc =
            server_config(certs.clone(), private_key.clone_key(), &[b"h2"]).map_err(mismatch)?;
        let http = server_config(certs, private_key, &[b"http/1.1"]).map_err(mismatch)?;
        Ok(TlsConfig {
            grpc: TlsAcceptor::from(Arc::new(grpc)),
            http: TlsAcceptor::from(Arc::new(http)),
        })
    }

    pub fn grpc_listener(&self, tcp: TcpListener) -> TlsListener {
        TlsListener::new(tcp, self.grpc.clone(), HANDSHAKE_TIMEOUT)
    }

    pub fn http_listener(&self, tcp: TcpListener) -> TlsListener {
        TlsListener::new(tcp, self.http.clone(), HANDSHAKE_TIMEOUT)
    }
}

type Handshake = Option<(TlsStream<TcpStream>, SocketAddr)>;

/// A TCP listener that hands out connections once their TLS handshake is done.
pub struct TlsListener {
    tcp: TcpListener,
    acceptor: TlsAcceptor,
    timeout: Duration,
    handshakes: JoinSet<Handshake>,
}

impl TlsListener {
    pub fn new(tcp: TcpListener, acceptor: TlsAcceptor, timeout: Duration) -> TlsListener {
        TlsListener {
            tcp,
            acceptor,
            timeout,
            handshakes: JoinSet::new(),
        }
    }

    /// The next connection through its handshake. Cancel-safe: a handshake under way goes on
    /// in its task and is returned by a later call.
    pub async fn next(&mut self) -> (TlsConn, SocketAddr) {
        loop {
            tokio::select! {
                // Connections ready to serve before new arrivals.
                biased;
                Some(done) = self.handshakes.join_next(), if !self.handshakes.is_empty() => {
                    if let Ok(Some((stream, addr))) = done {
                        return (TlsConn(stream), addr);
                    }
                }
                // axum's accept logs and retries the transient errors (e.g. out of descriptors).
                (tcp, addr) = axum::serve::Listener::accept(&mut self.tcp),
                    if self.handshakes.len() < MAX_HANDSHAKES => {
                    let _ = tcp.set_nodelay(true);
                    let handshake = self.acceptor.accept(tcp);
                    let timeout = self.timeout;
                    self.handshakes.spawn(async move {
                        match tokio::time::timeout(timeout, handshake).await {
                            Ok(Ok(stream)) => Some((stream, addr)),
                            Ok(Err(e)) => {
                                tracing::debug!(%addr, error = %e, "TLS handshake failed");
                                None
                            }
                            Err(_) => {
                                tracing::debug!(%addr, "TLS handshake timed out");
                                None
                            }
                        }
                    });
                }
            }
        }
    }

    /// The listener as tonic's incoming connection stream.
    pub fn into_incoming(
        self,
    ) -> impl tokio_stream::Stream<Item = Result<TlsConn, io::Error>> + Send + 'static {
        futures_util::stream::unfold(self, |mut listener| async move {
            let (conn, _) = listener.next().await;
            Some((Ok(conn), listener))
        })
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsConn;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (TlsConn, SocketAddr) {
        self.next().await
    }

    fn local_addr(&self) -> io::Result<SocketAddr> {
        self.tcp.local_addr()
    }
}

/// A server-side TLS connection; a type of ours so that it can tell tonic its peer address.
pub struct TlsConn(TlsStream<TcpStream>);

impl Connected for TlsConn {
    type ConnectInfo = tonic::transport::server::TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.0.get_ref().0.connect_info()
    }
}

impl AsyncRead for TlsConn {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_read(cx, buf)
    }
}

impl AsyncWrite for TlsConn {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.0).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.0).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.0.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_shutdown(cx)
    }
}
