//! How much one tenant may use: sessions held and frames per second, so that one tenant
//! cannot take every session slot or the workers' whole time (docs/serving.md#quotas).

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use super::auth::{Auth, Tenant};
use super::config::ServiceSettings;
use super::error::ServiceError;
use super::metrics::Metrics;

/// A token bucket holding up to one second of frames.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    tokens: f64,
    last: Instant,
}

impl Bucket {
    fn full(rate: u32, now: Instant) -> Bucket {
        Bucket {
            tokens: f64::from(rate),
            last: now,
        }
    }

    /// Takes one frame's token, or says how long until the next one.
    fn take(&mut self, rate: u32, now: Instant) -> Result<(), Duration> {
        let capacity = f64::from(rate);
        let refill = now.saturating_duration_since(self.last).as_secs_f64() * capacity;
        // A lowered rate (a reload) takes effect at once.
        self.tokens = (self.tokens + refill).min(capacity);
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            Ok(())
        } else {
            Err(Duration::from_secs_f64((1.0 - self.tokens) / capacity))
        }
    }
}

pub struct Quotas {
    auth: Arc<Auth>,
    metrics: Arc<Metrics>,
    max_sessions: usize,
    sessions_per_tenant: Option<usize>,
    frames_per_second: u32,
    /// A tenant removed by a reload leaves its bucket behind; tenants change only by the
    /// operator's hand, so the map stays as small as the keys file.
    buckets: Mutex<HashMap<Tenant, Bucket>>,
}

impl Quotas {
    pub fn new(settings: &ServiceSettings, auth: Arc<Auth>, metrics: Arc<Metrics>) -> Quotas {
        Quotas {
            auth,
            metrics,
            max_sessions: settings.max_sessions,
            sessions_per_tenant: settings.max_sessions_per_tenant,
            frames_per_second: settings.max_frames_per_second_per_tenant,
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// The most sessions `tenant` may hold, and where that number comes from. A quarter of
    /// `--max-sessions` by default once there are several tenants; a lone tenant (one key, or
    /// the anonymous one) has nobody to crowd out, so it may fill the server.
    pub fn session_limit(&self, tenant: &Tenant) -> (usize, &'static str) {
        if tenant.is_internal() {
            return (usize::MAX, "");
        }
        let ring = self.auth.ring();
        if let Some(n) = ring.limits(tenant).sessions {
            return (n, "sessions= of its line in --api-keys-file");
        }
        if let Some(n) = self.sessions_per_tenant {
            return (n, "--max-sessions-per-tenant");
        }
        if ring.tenants() > 1 {
            (
                (self.max_sessions / 4).max(1),
                "--max-sessions-per-tenant, by default a quarter of --max-sessions",
            )
        } else {
            (self.max_sessions, "--max-sessions")
        }
    }

    /// The refusal of a new session of `tenant`, which holds its limit; counted.
    pub fn sessions_refused(
        &self,
        tenant: &Tenant,
        (limit, source): (usize, &str),
    ) -> ServiceError {
        self.metrics.quota_rejected_sessions.inc();
        tracing::debug!(%tenant, limit, "session quota reached");
        ServiceError::overloaded(format!(
            "tenant {:?} holds its maximum of {limit} sessions ({source}); close one or retry later",
            tenant.name()
        ))
    }

    fn frames_per_second(&self, tenant: &Tenant) -> u32 {
        self.auth
            .ring()
            .limits(tenant)
            .frames_per_second
            .unwrap_or(self.frames_per_second)
    }

    /// Takes one frame of `tenant` from its per-second budget (every session of the tenant
    /// draws on the same one).
    pub fn admit_frame(&self, tenant: &Tenant, now: Instant) -> Result<(), ServiceError> {
        if tenant.is_internal() {
            return Ok(());
        }
        let rate = self.frames_per_second(tenant);
        if rate == 0 {
            return Ok(());
        }
        let taken = {
            let mut buckets = self.buckets.lock().unwrap_or_else(PoisonError::into_inner);
            buckets
                .entry(tenant.clone())
                .or_insert_with(|| Bucket::full(rate, now))
                .take(rate, now)
        };
        taken.map_err(|wait| {
            self.metrics.quota_rejected_frames.inc();
            ServiceError::Overloaded {
                message: format!(
                    "tenant {:?} is over its {rate} frames per second (--max-frames-per-second-per-tenant, or fps= in --api-keys-file); send this frame again later",
                    tenant.name()
                ),
                retry_after: wait,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quotas(settings: ServiceSettings) -> Quotas {
        let auth = Arc::new(Auth::from_settings(&settings).unwrap());
        let metrics = Arc::new(Metrics::new("test", "v"));
        Quotas::new(&settings, auth, metrics)
    }

    #[test]
    fn the_bucket_holds_one_second_and_refills_at_the_rate() {
        let q = quotas(ServiceSettings {
            max_frames_per_second_per_tenant: 4,
            ..ServiceSettings::default()
        });
        let t = Tenant::anonymous();
        let t0 = Instant::now();
        for _ in 0..4 {
            q.admit_frame(&t, t0).unwrap();
        }
        let Err(ServiceError::Overloaded {
            message,
            retry_after,
        }) = q.admit_frame(&t, t0)
        else {
            panic!("the fifth frame in one instant was admitted");
        };
        assert!(message.contains("4 frames per second"), "{message}");
        assert!(retry_after <= Duration::from_millis(250), "{retry_after:?}");
        // A quarter second later one token is back, and only one.
        let later = t0 + Duration::from_millis(250);
        q.admit_frame(&t, later).unwrap();
        assert!(q.admit_frame(&t, later).is_err());
        // Idle time refills to the capacity, not beyond.
        let much_later = t0 + Duration::from_secs(60);
        for _ in 0..4 {
            q.admit_frame(&t, much_later).unwrap();
        }
        assert!(q.admit_frame(&t, much_later).is_err());
        assert_eq!(q.metrics.quota_rejected_frames.get(), 3);
        // The server itself is never limited.
        for _ in 0..10 {
            q.admit_frame(&Tenant::internal(), t0).unwrap();
        }
    }

    #[test]
    fn the_session_quota_defaults_to_a_quarter_only_with_several_tenants() {
        let one = quotas(ServiceSettings {
            max_sessions: 10,
            ..ServiceSettings::default()
        });
        assert_eq!(one.session_limit(&Tenant::anonymous()).0, 10);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys");
        std::fs::write(
            &path,
            "a aaaaaaaaaaaaaaaa\nb bbbbbbbbbbbbbbbb sessions=7 fps=0\n",
        )
        .unwrap();
        let several = ServiceSettings {
            max_sessions: 10,
            api_keys_file: Some(path),
            max_frames_per_second_per_tenant: 5,
            ..ServiceSettings::default()
        };
        let q = quotas(several.clone());
        let a = q.auth.identify(Some("Bearer aaaaaaaaaaaaaaaa")).unwrap();
        let b = q.auth.identify(Some("Bearer bbbbbbbbbbbbbbbb")).unwrap();
        assert_eq!(q.session_limit(&a).0, 2);
        assert_eq!(q.session_limit(&b).0, 7);
        assert_eq!(q.frames_per_second(&a), 5);
        assert_eq!(q.frames_per_second(&b), 0);
        let flag = quotas(ServiceSettings {
            max_sessions_per_tenant: Some(3),
            ..several
        });
        assert_eq!(flag.session_limit(&a).0, 3);
        let e = flag.sessions_refused(&a, flag.session_limit(&a));
        assert!(
            e.to_string().contains(
                "tenant \"a\" holds its maximum of 3 sessions (--max-sessions-per-tenant)"
            ),
            "{e}"
        );
    }
}
