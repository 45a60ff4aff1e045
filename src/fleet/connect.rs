//! Channels to a set of tracking servers: URL normalisation, connecting with a clear error per
//! server, waiting for readiness (grpc.health.v1), and the per-session request metadata.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use tonic::metadata::MetadataValue;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

use crate::error::{Error, Result};
use crate::server::proto::tracker_client::TrackerClient;
use crate::server::service::TRACKER_SERVICE;

/// Largest message either way: a full frame is a few MB, above tonic's 4 MiB default.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// One server: its URL (as routing hashes it) and a client on one HTTP/2 connection, which
/// carries all of this process's streams to it.
#[derive(Clone)]
pub struct ServerHandle {
    pub url: String,
    pub client: TrackerClient<Channel>,
}

/// How a client proves itself to the servers and checks them: the API key it sends, and for
/// `https://` servers the CA certificate (PEM) that signed theirs, beside the system's roots.
#[derive(Debug, Clone, Default)]
pub struct Access {
    pub api_key: Option<String>,
    pub tls_ca: Option<PathBuf>,
}

impl Access {
    pub fn key(api_key: Option<String>) -> Access {
        Access {
            api_key,
            tls_ca: None,
        }
    }

    /// The TLS settings for `url`, or none for `http://`; a CA given for a plaintext URL is a
    /// mistake worth naming rather than a certificate silently unused.
    fn tls_for(&self, url: &str) -> Result<Option<ClientTlsConfig>> {
        if !url.starts_with("https://") {
            return match &self.tls_ca {
                Some(ca) => Err(Error::InvalidArgument(format!(
                    "--tls-ca {} is set but {url} is plaintext; write https://",
                    ca.display()
                ))),
                None => Ok(None),
            };
        }
        let mut tls = ClientTlsConfig::new().with_enabled_roots();
        if let Some(ca) = &self.tls_ca {
            let pem = std::fs::read(ca).map_err(|e| {
                Error::InvalidArgument(format!("--tls-ca {}: cannot read it: {e}", ca.display()))
            })?;
            if !pem.starts_with(b"-----BEGIN") {
                return Err(Error::InvalidArgument(format!(
                    "--tls-ca {}: not a PEM certificate (it must start with -----BEGIN)",
                    ca.display()
                )));
            }
            tls = tls.ca_certificate(Certificate::from_pem(pem));
        }
        Ok(Some(tls))
    }
}

/// The servers a run talks to, and the API key it sends.
#[derive(Clone)]
pub struct Fleet {
    pub servers: Vec<ServerHandle>,
    api_key: Option<String>,
}

/// `host:port` becomes `http://host:port`; a trailing `/` is dropped.
pub fn normalise_url(text: &str) -> Result<String> {
    let t = text.trim().trim_end_matches('/');
    if t.is_empty() {
        return Err(Error::InvalidArgument("--server has an empty URL".into()));
    }
    if t.contains("://") {
        if !(t.starts_with("http://") || t.starts_with("https://")) {
            return Err(Error::InvalidArgument(format!(
                "--server {text:?}: only http:// and https:// URLs are supported"
            )));
        }
        Ok(t.to_string())
    } else {
        Ok(format!("http://{t}"))
    }
}

impl Fleet {
    /// Connects to every server (each within `timeout`) and waits until each reports SERVING.
    pub async fn connect(urls: &[String], access: Access, timeout: Duration) -> Result<Fleet> {
        if urls.is_empty() {
            return Err(Error::InvalidArgument(
                "--server needs at least one URL".into(),
            ));
        }
        let mut servers = Vec::with_capacity(urls.len());
        for raw in urls {
            let url = normalise_url(raw)?;
            if servers.iter().any(|s: &ServerHandle| s.url == url) {
                return Err(Error::InvalidArgument(format!(
                    "--server lists {url} twice"
                )));
            }
            let mut endpoint = Endpoint::from_shared(url.clone()).map_err(|e| {
                Error::InvalidArgument(format!("--server {raw:?} is not a URL: {e}"))
            })?;
            if let Some(tls) = access.tls_for(&url)? {
                endpoint = endpoint.tls_config(tls).map_err(|e| {
                    Error::InvalidArgument(format!("TLS for {url}: {}", error_chain(&e)))
                })?;
            }
            let channel = endpoint
                .connect_timeout(timeout)
                .tcp_nodelay(true)
                .connect()
                .await
                .map_err(|e| {
                    Error::Server(format!("cannot connect to {url}: {}", error_chain(&e)))
                })?;
            let fleet = Fleet {
                servers: Vec::new(),
                api_key: access.api_key.clone(),
            };
            fleet.wait_serving(&url, channel.clone(), timeout).await?;
            let client = TrackerClient::new(channel)
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES);
            servers.push(ServerHandle { url, client });
        }
        Ok(Fleet {
            servers,
            api_key: access.api_key,
        })
    }

    async fn wait_serving(&self, url: &str, channel: Channel, timeout: Duration) -> Result<()> {
        let mut health = HealthClient::new(channel);
        let deadline = Instant::now() + timeout;
        loop {
            let request = self.request(
                HealthCheckRequest {
                    service: TRACKER_SERVICE.to_string(),
                },
                None,
            )?;
            let status = match health.check(request).await {
                Ok(r) if r.get_ref().status == ServingStatus::Serving as i32 => return Ok(()),
                Ok(r) => format!("health status {}", r.get_ref().status),
                Err(s) => format!("{}: {}", s.code(), s.message()),
            };
            if Instant::now() >= deadline {
                return Err(Error::Server(format!(
                    "{url} is not serving {TRACKER_SERVICE} after {:.0} s ({status})",
                    timeout.as_secs_f64()
                )));
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// The server that owns session `key`.
    pub fn route(&self, key: &str) -> &ServerHandle {
        // `connect` refuses an empty list, so there is always an owner.
        self.routes(key)[0]
    }

    /// Every server, in the order a session of `key` tries them: its owner first, then where
    /// it fails over to.
    pub fn routes(&self, key: &str) -> Vec<&ServerHandle> {
        let urls: Vec<&str> = self.servers.iter().map(|s| s.url.as_str()).collect();
        super::route::preference(&urls, key)
            .into_iter()
            .map(|i| &self.servers[i])
            .collect()
    }

    /// A request with the API key and, for session calls, `x-session-id` (what an L7 balancer
    /// hashes to keep a session on one pod).
    pub fn request<T>(&self, message: T, session_id: Option<&str>) -> Result<tonic::Request<T>> {
        let mut request = tonic::Request::new(message);
        if let Some(id) = session_id {
            let v = MetadataValue::try_from(id).map_err(|_| {
                Error::InvalidArgument(format!("session id {id:?} is not a valid header value"))
            })?;
            request.metadata_mut().insert("x-session-id", v);
        }
        if let Some(key) = &self.api_key {
            let v = MetadataValue::try_from(format!("Bearer {key}")).map_err(|_| {
                Error::InvalidArgument("--api-key is not a valid header value".into())
            })?;
            request.metadata_mut().insert("authorization", v);
        }
        Ok(request)
    }
}

/// An error and its sources on one line ("transport error: connection refused").
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_get_a_scheme_and_lose_a_trailing_slash() {
        assert_eq!(
            normalise_url("localhost:50051").unwrap(),
            "http://localhost:50051"
        );
        assert_eq!(normalise_url("http://a:1/").unwrap(), "http://a:1");
        assert!(normalise_url("grpc://a:1").is_err());
        assert!(normalise_url(" ").is_err());
    }
}
