//! Who is calling: the API keys of `--api-key` and `--api-keys-file`, and the tenant each one
//! names (docs/serving.md#security).
//!
//! A presented key is compared with every configured key, in constant time and without an
//! early exit, over SHA-256 digests: the time a lookup takes depends on how many keys there
//! are, not on how much of one the caller guessed, nor on their lengths.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, PoisonError, RwLock};

use sha2::{Digest, Sha256};

use super::config::ServiceSettings;

/// The tenant `--api-key` names.
pub const DEFAULT_TENANT: &str = "default";
/// The one tenant of a server without keys: its callers cannot be told apart.
pub const ANONYMOUS_TENANT: &str = "anonymous";
/// A keys file's keys are at least this long (16 random characters are about 95 bits).
pub const MIN_KEY_CHARS: usize = 16;
pub const MAX_TENANT_NAME_CHARS: usize = 64;
/// A keys file is a short list written by hand or by a secret store; anything larger is
/// a wrong path.
const MAX_KEYS_FILE_BYTES: u64 = 1024 * 1024;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Kind {
    Keyed,
    Anonymous,
    /// The server's own work (warm-up): no request ever resolves to it, so its sessions are
    /// nobody's to read.
    Internal,
}

/// Who a request comes from: the tenant its key names, or the anonymous tenant of a server
/// without keys. Two tenants are the same when name and kind are, so a tenant whose key is
/// rotated by a reload keeps its sessions.
#[derive(Clone, PartialEq, Eq, Hash)]
pub struct Tenant {
    name: Arc<str>,
    kind: Kind,
}

impl Tenant {
    pub fn anonymous() -> Tenant {
        Tenant {
            name: ANONYMOUS_TENANT.into(),
            kind: Kind::Anonymous,
        }
    }

    pub fn internal() -> Tenant {
        Tenant {
            name: "(server)".into(),
            kind: Kind::Internal,
        }
    }

    pub(crate) fn keyed(name: &str) -> Tenant {
        Tenant {
            name: name.into(),
            kind: Kind::Keyed,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn is_internal(&self) -> bool {
        self.kind == Kind::Internal
    }
}

impl fmt::Debug for Tenant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Tenant({:?})", self.name)
    }
}

impl fmt::Display for Tenant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)
    }
}

/// A tenant's own quotas from its line of the keys file; unset ones take the server's.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TenantLimits {
    pub sessions: Option<usize>,
    /// 0: unlimited, whatever the server's default.
    pub frames_per_second: Option<u32>,
}

struct Entry {
    digest: [u8; 32],
    tenant: Tenant,
    limits: TenantLimits,
}

/// The configured keys: empty means the server is open (every caller is the anonymous tenant).
#[derive(Default)]
pub struct KeyRing {
    entries: Vec<Entry>,
}

fn digest(key: &str) -> [u8; 32] {
    Sha256::digest(key.as_bytes()).into()
}

/// 1 when `a == b`, else 0, touching every byte and without a data-dependent branch.
fn ct_equal(a: &[u8; 32], b: &[u8; 32]) -> usize {
    let diff = a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y));
    // diff − 1 borrows into the high byte only when diff is 0.
    usize::from((u16::from(diff).wrapping_sub(1) >> 8) as u8 & 1)
}

fn valid_tenant_name(name: &str) -> bool {
    !name.is_empty()
        && name.chars().count() <= MAX_TENANT_NAME_CHARS
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

/// What is wrong with a key of the keys file, if anything; never quotes the key.
fn key_problem(key: &str) -> Option<String> {
    if !key.bytes().all(|b| b.is_ascii_graphic()) {
        return Some(
            "the key has a character that is not visible ASCII, which an `authorization` header cannot carry".into(),
        );
    }
    if key.len() < MIN_KEY_CHARS {
        return Some(format!(
            "the key has {} characters; use at least {MIN_KEY_CHARS} random ones (e.g. `openssl rand -hex 16`)",
            key.len()
        ));
    }
    None
}

fn parse_limits(path: &Path, line: usize, options: &[&str]) -> crate::Result<TenantLimits> {
    let mut limits = TenantLimits::default();
    for option in options {
        let bad = |message: String| crate::Error::parse(path, line, message);
        let Some((name, value)) = option.split_once('=') else {
            return Err(bad(format!(
                "{option:?} is not an option: after TENANT KEY come only `sessions=N` and `fps=N`"
            )));
        };
        match name {
            "sessions" => {
                if limits.sessions.is_some() {
                    return Err(bad("`sessions=` is given twice".into()));
                }
                let n: usize =
                    value.parse().ok().filter(|n| *n > 0).ok_or_else(|| {
                        bad(format!("sessions={value}: expected a positive count"))
                    })?;
                limits.sessions = Some(n);
            }
            "fps" => {
                if limits.frames_per_second.is_some() {
                    return Err(bad("`fps=` is given twice".into()));
                }
                let n: u32 = value.parse().map_err(|_| {
                    bad(format!(
                        "fps={value}: expected frames per second, a whole number (0: unlimited)"
                    ))
                })?;
                limits.frames_per_second = Some(n);
            }
            other => {
                return Err(bad(format!(
                    "unknown option {other:?}: after TENANT KEY come only `sessions=N` and `fps=N`"
                )));
            }
        }
    }
    Ok(limits)
}

impl KeyRing {
    /// The keys of `--api-key` (tenant [`DEFAULT_TENANT`]) and of a keys file's text.
    pub fn build(api_key: Option<&str>, file: Option<(&Path, &str)>) -> crate::Result<KeyRing> {
        let mut ring = KeyRing::default();
        // Where each tenant and key came from, for the duplicate errors.
        let mut tenants: HashMap<String, String> = HashMap::new();
        let mut keys: HashMap<[u8; 32], String> = HashMap::new();
        if let Some(key) = api_key {
            if key.is_empty() {
                return Err(crate::Error::InvalidArgument(
                    "--api-key / BEVTRACK_API_KEY is set but empty".into(),
                ));
            }
            let d = digest(key);
            tenants.insert(DEFAULT_TENANT.into(), "--api-key".into());
            keys.insert(d, format!("tenant {DEFAULT_TENANT:?} of --api-key"));
            ring.entries.push(Entry {
                digest: d,
                tenant: Tenant::keyed(DEFAULT_TENANT),
                limits: TenantLimits::default(),
            });
        }
        let Some((path, text)) = file else {
            return Ok(ring);
        };
        let from_file = ring.entries.len();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let fields: Vec<&str> = raw.split_whitespace().collect();
            let (name, key, options) = match fields.as_slice() {
                [] => continue,
                [first, ..] if first.starts_with('#') => continue,
                [name] => {
                    return Err(crate::Error::parse(
                        path,
                        line,
                        format!(
                            "tenant {name:?} has no key: expected `TENANT KEY [sessions=N] [fps=N]`"
                        ),
                    ));
                }
                [name, key, options @ ..] => (*name, *key, options),
            };
            if !valid_tenant_name(name) {
                return Err(crate::Error::parse(
                    path,
                    line,
                    format!(
                        "tenant name {name:?} is not 1–{MAX_TENANT_NAME_CHARS} characters of letters, digits, `.`, `_` and `-`"
                    ),
                ));
            }
            if let Some(problem) = key_problem(key) {
                return Err(crate::Error::parse(
                    path,
                    line,
                    format!("tenant {name:?}: {problem}"),
                ));
            }
            let limits = parse_limits(path, line, options)?;
            if let Some(first) = tenants.get(name) {
                return Err(crate::Error::parse(
                    path,
                    line,
                    format!(
                        "tenant {name:?} is already defined ({first}); tenant names must be unique"
                    ),
                ));
            }
            let d = digest(key);
            if let Some(first) = keys.get(&d) {
                return Err(crate::Error::parse(
                    path,
                    line,
                    format!(
                        "the key of tenant {name:?} is also the key of {first}; every tenant needs its own key"
                    ),
                ));
            }
            tenants.insert(name.to_string(), format!("line {line}"));
            keys.insert(d, format!("tenant {name:?} on line {line}"));
            ring.entries.push(Entry {
                digest: d,
                tenant: Tenant::keyed(name),
                limits,
            });
        }
        if ring.entries.len() == from_file {
            // An empty file must not open a server its operator meant to lock.
            return Err(crate::Error::invalid_file(
                path,
                "--api-keys-file holds no keys: give one `TENANT KEY` a line",
            ));
        }
        Ok(ring)
    }

    /// Whether no key is configured: then every caller is the anonymous tenant.
    pub fn is_open(&self) -> bool {
        self.entries.is_empty()
    }

    /// The number of tenants (one per key).
    pub fn tenants(&self) -> usize {
        self.entries.len()
    }

    /// The tenant whose key `token` is. Every key is compared, whether or not one matched.
    pub fn identify(&self, token: &str) -> Option<Tenant> {
        let presented = digest(token);
        let mut found = 0usize;
        for (i, entry) in self.entries.iter().enumerate() {
            // Keys are unique, so at most one entry sets its bits.
            found |= ct_equal(&entry.digest, &presented).wrapping_neg() & (i + 1);
        }
        let found = std::hint::black_box(found);
        found
            .checked_sub(1)
            .and_then(|i| self.entries.get(i))
            .map(|e| e.tenant.clone())
    }

    /// The keys file's quotas of `tenant` (none for a tenant not in the ring).
    pub fn limits(&self, tenant: &Tenant) -> TenantLimits {
        self.entries
            .iter()
            .find(|e| e.tenant == *tenant)
            .map(|e| e.limits)
            .unwrap_or_default()
    }
}

fn read_keys_file(path: &Path) -> crate::Result<String> {
    let size = std::fs::metadata(path)
        .map_err(|e| crate::Error::io(path, e))?
        .len();
    if size > MAX_KEYS_FILE_BYTES {
        return Err(crate::Error::invalid_file(
            path,
            format!(
                "--api-keys-file is {size} bytes, more than the {MAX_KEYS_FILE_BYTES} a keys file may have; is it the right file?"
            ),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| crate::Error::io(path, e))?;
    String::from_utf8(bytes).map_err(|e| {
        crate::Error::invalid_file(
            path,
            format!(
                "--api-keys-file is not UTF-8 text (byte {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// The keys in force, swapped whole by a reload: a request sees the old ring or the new one,
/// never a mix.
pub struct Auth {
    ring: RwLock<Arc<KeyRing>>,
    api_key: Option<String>,
    file: Option<PathBuf>,
}

impl Auth {
    pub fn from_settings(settings: &ServiceSettings) -> crate::Result<Auth> {
        let auth = Auth {
            ring: RwLock::new(Arc::new(KeyRing::default())),
            api_key: settings.api_key.clone(),
            file: settings.api_keys_file.clone(),
        };
        auth.reload()?;
        Ok(auth)
    }

    /// Rereads `--api-keys-file` (with `--api-key`) and puts the new keys in force; on an
    /// error the keys in force stay. Returns the number of tenants.
    pub fn reload(&self) -> crate::Result<usize> {
        let text = self.file.as_deref().map(read_keys_file).transpose()?;
        let file = self.file.as_deref().zip(text.as_deref());
        let ring = Arc::new(KeyRing::build(self.api_key.as_deref(), file)?);
        let tenants = ring.tenants();
        *self.ring.write().unwrap_or_else(PoisonError::into_inner) = ring;
        Ok(tenants)
    }

    pub fn keys_file(&self) -> Option<&Path> {
        self.file.as_deref()
    }

    pub fn ring(&self) -> Arc<KeyRing> {
        self.ring
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The caller an `authorization` header value names: `Bearer <key>` of a configured key,
    /// anyone when no key is configured, else nobody.
    pub fn identify(&self, authorization: Option<&str>) -> Option<Tenant> {
        let ring = self.ring();
        if ring.is_open() {
            return Some(Tenant::anonymous());
        }
        ring.identify(authorization?.strip_prefix("Bearer ")?)
    }
}

/// Rereads the keys file on every SIGHUP until aborted; nothing to do without a keys file.
/// The handler is installed before this returns, so a SIGHUP sent once the server answers
/// cannot take the default action (exit).
#[cfg(unix)]
pub fn reload_on_sighup(auth: Arc<Auth>) -> crate::Result<Option<tokio::task::JoinHandle<()>>> {
    use tokio::signal::unix::{SignalKind, signal};
    let Some(file) = auth.keys_file().map(Path::to_path_buf) else {
        return Ok(None);
    };
    let mut hangups = signal(SignalKind::hangup()).map_err(|e| {
        crate::Error::Server(format!(
            "cannot listen for SIGHUP, which reloads --api-keys-file: {e}"
        ))
    })?;
    Ok(Some(tokio::spawn(async move {
        while hangups.recv().await.is_some() {
            let auth = auth.clone();
            // A file read can block (a network mount); keep it off the runtime's workers.
            let result = tokio::task::spawn_blocking(move || auth.reload())
                .await
                .unwrap_or_else(|e| Err(crate::Error::Server(format!("reload failed: {e}"))));
            match result {
                Ok(tenants) => {
                    tracing::info!(file = %file.display(), tenants, "SIGHUP: API keys reloaded");
                }
                Err(e) => tracing::error!(
                    error = %e,
                    "SIGHUP: API keys not reloaded; the previous keys stay in force"
                ),
            }
        }
    })))
}

#[cfg(not(unix))]
pub fn reload_on_sighup(_auth: Arc<Auth>) -> crate::Result<Option<tokio::task::JoinHandle<()>>> {
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY_A: &str = "aaaaaaaaaaaaaaaa-key-of-a";
    const KEY_B: &str = "bbbbbbbbbbbbbbbb-key-of-b";

    fn ring(text: &str) -> crate::Result<KeyRing> {
        KeyRing::build(None, Some((Path::new("keys.txt"), text)))
    }

    fn error(text: &str) -> String {
        match ring(text) {
            Ok(_) => panic!("{text:?} parsed"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_keys_file_names_tenants_and_their_quotas() {
        let text = format!(
            "# tenants\n\n  alpha {KEY_A}\n\tbeta.2 {KEY_B} sessions=3 fps=0  \n   # indented comment\n"
        );
        let r = ring(&text).unwrap();
        assert_eq!(r.tenants(), 2);
        let a = r.identify(KEY_A).unwrap();
        let b = r.identify(KEY_B).unwrap();
        assert_eq!(a.name(), "alpha");
        assert_eq!(b.name(), "beta.2");
        assert_ne!(a, b);
        assert_eq!(r.limits(&a), TenantLimits::default());
        assert_eq!(
            r.limits(&b),
            TenantLimits {
                sessions: Some(3),
                frames_per_second: Some(0)
            }
        );
    }

    #[test]
    fn each_bad_line_is_refused_naming_file_and_line() {
        let cases = [
            (
                "alpha\n".to_string(),
                "keys.txt:1: tenant \"alpha\" has no key",
            ),
            (format!("\nal pha! {KEY_A}\n"), "keys.txt:2:"),
            (format!("al!pha {KEY_A}\n"), "is not 1–64 characters"),
            (
                format!("{} {KEY_A}\n", "t".repeat(65)),
                "is not 1–64 characters",
            ),
            ("alpha short\n".to_string(), "the key has 5 characters"),
            ("alpha ääääääääääääääää\n".to_string(), "not visible ASCII"),
            (
                format!("alpha {KEY_A} sessions=0\n"),
                "sessions=0: expected a positive count",
            ),
            (format!("alpha {KEY_A} sessions=x\n"), "sessions=x"),
            (format!("alpha {KEY_A} fps=-1\n"), "fps=-1"),
            (
                format!("alpha {KEY_A} fps=1 fps=2\n"),
                "`fps=` is given twice",
            ),
            (
                format!("alpha {KEY_A} burst=4\n"),
                "unknown option \"burst\"",
            ),
            (
                format!("alpha {KEY_A} extra\n"),
                "\"extra\" is not an option",
            ),
            (
                format!("alpha {KEY_A}\nalpha {KEY_B}\n"),
                "keys.txt:2: tenant \"alpha\" is already defined (line 1)",
            ),
            (
                format!("alpha {KEY_A}\nbeta {KEY_A}\n"),
                "keys.txt:2: the key of tenant \"beta\" is also the key of tenant \"alpha\" on line 1",
            ),
            ("# only comments\n\n".to_string(), "holds no keys"),
        ];
        for (text, want) in cases {
            let e = error(&text);
            assert!(e.contains(want), "{text:?}: {e}");
            assert!(
                !e.contains(KEY_A) && !e.contains(KEY_B),
                "a key leaked: {e}"
            );
        }
    }

    #[test]
    fn the_api_key_is_the_default_tenant_beside_the_file() {
        let file = format!("alpha {KEY_A}\n");
        let r = KeyRing::build(Some("s3cret"), Some((Path::new("k"), &file))).unwrap();
        assert_eq!(r.identify("s3cret").unwrap().name(), DEFAULT_TENANT);
        assert_eq!(r.identify(KEY_A).unwrap().name(), "alpha");
        let clash = format!("default {KEY_B}\n");
        let e = KeyRing::build(Some("s3cret"), Some((Path::new("k"), &clash)))
            .err()
            .unwrap();
        assert!(e.to_string().contains("already defined (--api-key)"), "{e}");
        let same = format!("alpha {KEY_A}\n");
        let e = KeyRing::build(Some(KEY_A), Some((Path::new("k"), &same)))
            .err()
            .unwrap();
        assert!(e.to_string().contains("of --api-key"), "{e}");
    }

    #[test]
    fn lookup_finds_exactly_the_configured_keys() {
        let r = ring(&format!("alpha {KEY_A}\nbeta {KEY_B}\n")).unwrap();
        for wrong in [
            "",
            "a",
            &KEY_A[..KEY_A.len() - 1],
            &format!("{KEY_A}x"),
            "KEY",
        ] {
            assert!(r.identify(wrong).is_none(), "{wrong:?}");
        }
        assert_eq!(r.identify(KEY_B).unwrap().name(), "beta");
        assert!(KeyRing::default().identify(KEY_A).is_none());
    }

    #[test]
    fn constant_time_equality_is_exact() {
        let a = digest("x");
        let mut b = a;
        assert_eq!(ct_equal(&a, &b), 1);
        for i in [0, 17, 31] {
            for bit in [1u8, 0x80] {
                b = a;
                b[i] ^= bit;
                assert_eq!(ct_equal(&a, &b), 0, "byte {i} bit {bit}");
            }
        }
    }

    #[test]
    fn identify_reads_bearer_headers_and_an_open_server_takes_anyone() {
        let open = Auth::from_settings(&ServiceSettings::default()).unwrap();
        assert_eq!(open.identify(None), Some(Tenant::anonymous()));
        let locked = Auth::from_settings(&ServiceSettings {
            api_key: Some("s3cret".into()),
            ..ServiceSettings::default()
        })
        .unwrap();
        assert_eq!(
            locked.identify(Some("Bearer s3cret")).unwrap().name(),
            DEFAULT_TENANT
        );
        assert_eq!(locked.identify(Some("Bearer s3cret2")), None);
        assert_eq!(locked.identify(Some("s3cret")), None);
        assert_eq!(locked.identify(None), None);
        assert_ne!(Tenant::internal(), Tenant::anonymous());
    }

    #[test]
    fn a_bad_reload_keeps_the_keys_in_force() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys");
        std::fs::write(&path, format!("alpha {KEY_A}\n")).unwrap();
        let auth = Auth::from_settings(&ServiceSettings {
            api_keys_file: Some(path.clone()),
            ..ServiceSettings::default()
        })
        .unwrap();
        let bearer = |k: &str| format!("Bearer {k}");
        assert!(auth.identify(Some(&bearer(KEY_A))).is_some());
        std::fs::write(&path, format!("beta {KEY_B}\n")).unwrap();
        assert_eq!(auth.reload().unwrap(), 1);
        assert!(auth.identify(Some(&bearer(KEY_A))).is_none());
        assert_eq!(auth.identify(Some(&bearer(KEY_B))).unwrap().name(), "beta");
        std::fs::write(&path, "beta\n").unwrap();
        assert!(auth.reload().is_err());
        assert!(auth.identify(Some(&bearer(KEY_B))).is_some());
        std::fs::remove_file(&path).unwrap();
        assert!(auth.reload().is_err());
        assert!(auth.identify(Some(&bearer(KEY_B))).is_some());
    }
}
