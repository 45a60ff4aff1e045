//! Where sessions outlive their server: a Redis (or Valkey) holding one record per session —
//! its snapshot (`snapshot.rs`), its owner and a **generation** — so another server can take a
//! session over and continue it exactly (docs/serving.md#sessions-that-survive-their-server).
//!
//! Every change of a record is one Lua script, so it is atomic: a takeover increments the
//! generation, and a write succeeds only while the writer's generation is still the record's.
//! The server that lost a session learns it at its next write and stops applying its frames:
//! no two servers ever apply frames to one session. Each request has a hard time limit, so a
//! store that hangs delays a frame by at most [`STORE_TIMEOUT`] and the frames keep flowing.

use std::time::Duration;

use redis::aio::{ConnectionManager, ConnectionManagerConfig};
use redis::{AsyncCommands, Script};

use crate::error::{Error, Result};

/// The most one store request may take before the frame is answered without it.
pub const STORE_TIMEOUT: Duration = Duration::from_millis(250);

const KEY_PREFIX: &str = "bevtrack:session:";

/// A new session's record, unless one of its id exists (another server's session).
const CREATE: &str = r"
if redis.call('EXISTS', KEYS[1]) == 1 then return 0 end
redis.call('HSET', KEYS[1], 'gen', 1, 'owner', ARGV[1], 'snap', ARGV[2])
redis.call('PEXPIRE', KEYS[1], ARGV[3])
return 1
";

/// The record after a frame, unless a takeover raised the generation past the writer's. A
/// record that is gone (the store restarted empty) is written again.
const SAVE: &str = r"
local g = tonumber(redis.call('HGET', KEYS[1], 'gen') or '0')
if g > tonumber(ARGV[1]) then return {0, g} end
redis.call('HSET', KEYS[1], 'gen', ARGV[1], 'owner', ARGV[2], 'snap', ARGV[3])
redis.call('PEXPIRE', KEYS[1], ARGV[4])
return {1, tonumber(ARGV[1])}
";

/// A takeover: the next generation and the snapshot, for the record's owner only (another
/// tenant's session is as absent as a missing one); {-1, size} when the snapshot is too big.
const CLAIM: &str = r"
if redis.call('HGET', KEYS[1], 'owner') ~= ARGV[1] then return {0, ''} end
local n = redis.call('HSTRLEN', KEYS[1], 'snap')
if n > tonumber(ARGV[2]) then return {-1, tostring(n)} end
local g = redis.call('HINCRBY', KEYS[1], 'gen', 1)
redis.call('PEXPIRE', KEYS[1], ARGV[3])
return {g, redis.call('HGET', KEYS[1], 'snap')}
";

/// A closed session's record, if the closer still owns it.
const REMOVE: &str = r"
if tonumber(redis.call('HGET', KEYS[1], 'gen') or '0') == tonumber(ARGV[1]) then
  return redis.call('DEL', KEYS[1])
end
return 0
";

/// What a write after a frame found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Saved {
    Written,
    /// Another server holds the session now, under this generation.
    Moved(u64),
}

/// What a takeover found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Claimed {
    /// The session, now under `generation`, and its snapshot.
    Taken { generation: u64, snapshot: Vec<u8> },
    /// No session of this id and owner in the store.
    Absent,
    /// A snapshot of this many bytes, more than the caller reads.
    TooLarge(u64),
}

/// The store failed or did not answer in time.
#[derive(Debug, Clone, thiserror::Error)]
#[error("state store {url}: {message}")]
pub struct StoreError {
    pub url: String,
    pub message: String,
}

pub struct StateStore {
    conn: ConnectionManager,
    /// The URL without its password, for messages and logs.
    url: String,
    ttl: Duration,
    create: Script,
    save: Script,
    claim: Script,
    remove: Script,
}

/// `redis://user:secret@host/0` → `redis://user:***@host/0`: a URL fit for logs.
pub fn redacted(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(scheme), Some(at)) if at > scheme => match url[scheme + 3..at].find(':') {
            Some(colon) => format!("{}:***{}", &url[..scheme + 3 + colon], &url[at..]),
            None => url.to_string(),
        },
        _ => url.to_string(),
    }
}

fn millis(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX).max(1)
}

impl StateStore {
    /// Connects to `url` (`redis://HOST:PORT[/DB]`); records expire `ttl` after their last
    /// write (the server's idle timeout). Fails when the store cannot be reached.
    pub async fn connect(url: &str, ttl: Duration) -> Result<StateStore> {
        let shown = redacted(url);
        let fail = |why: String| {
            Error::Server(format!(
                "--state-store {shown}: {why} (start a Redis there, or serve without --state-store)"
            ))
        };
        let client = redis::Client::open(url).map_err(|e| fail(format!("not a Redis URL: {e}")))?;
        let config = ConnectionManagerConfig::new()
            .set_connection_timeout(Some(Duration::from_secs(1)))
            .set_response_timeout(Some(STORE_TIMEOUT))
            .set_number_of_retries(1)
            .set_max_delay(Duration::from_millis(200));
        let mut conn = tokio::time::timeout(
            Duration::from_secs(3),
            client.get_connection_manager_with_config(config),
        )
        .await
        .map_err(|_| fail("no answer within 3 s".to_string()))?
        .map_err(|e| fail(format!("cannot connect: {e}")))?;
        let pong: String = redis::cmd("PING")
            .query_async(&mut conn)
            .await
            .map_err(|e| fail(format!("PING failed: {e}")))?;
        tracing::info!(store = %shown, reply = %pong, "state store connected");
        Ok(StateStore {
            conn,
            url: shown,
            ttl,
            create: Script::new(CREATE),
            save: Script::new(SAVE),
            claim: Script::new(CLAIM),
            remove: Script::new(REMOVE),
        })
    }

    fn key(id: &str) -> String {
        format!("{KEY_PREFIX}{id}")
    }

    async fn bounded<T>(
        &self,
        what: &str,
        call: impl std::future::Future<Output = redis::RedisResult<T>>,
    ) -> Result<T, StoreError> {
        let error = |message: String| StoreError {
            url: self.url.clone(),
            message,
        };
        match tokio::time::timeout(STORE_TIMEOUT, call).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(error(format!("{what}: {e}"))),
            Err(_) => Err(error(format!(
                "{what}: no answer within {} ms",
                STORE_TIMEOUT.as_millis()
            ))),
        }
    }

    /// Records a new session under generation 1; false when a session of this id is in the
    /// store already.
    pub async fn create(&self, id: &str, owner: &str, snapshot: &[u8]) -> Result<bool, StoreError> {
        let mut conn = self.conn.clone();
        let mut call = self.create.key(Self::key(id));
        call.arg(owner).arg(snapshot).arg(millis(self.ttl));
        let created: i64 = self.bounded("create", call.invoke_async(&mut conn)).await?;
        Ok(created == 1)
    }

    /// Writes the session's snapshot under `generation`, unless it moved.
    pub async fn save(
        &self,
        id: &str,
        generation: u64,
        owner: &str,
        snapshot: &[u8],
    ) -> Result<Saved, StoreError> {
        let mut conn = self.conn.clone();
        let mut call = self.save.key(Self::key(id));
        call.arg(generation)
            .arg(owner)
            .arg(snapshot)
            .arg(millis(self.ttl));
        let (written, stored): (i64, u64) =
            self.bounded("save", call.invoke_async(&mut conn)).await?;
        Ok(if written == 1 {
            Saved::Written
        } else {
            Saved::Moved(stored)
        })
    }

    /// Takes session `id` of `owner` over: its generation goes up by one, so its previous
    /// server's next write fails.
    pub async fn claim(
        &self,
        id: &str,
        owner: &str,
        max_bytes: usize,
    ) -> Result<Claimed, StoreError> {
        let mut conn = self.conn.clone();
        let mut call = self.claim.key(Self::key(id));
        call.arg(owner).arg(max_bytes).arg(millis(self.ttl));
        let (code, body): (i64, Vec<u8>) =
            self.bounded("claim", call.invoke_async(&mut conn)).await?;
        Ok(match code {
            0 => Claimed::Absent,
            -1 => Claimed::TooLarge(
                std::str::from_utf8(&body)
                    .ok()
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(u64::MAX),
            ),
            g => Claimed::Taken {
                generation: u64::try_from(g).unwrap_or(0),
                snapshot: body,
            },
        })
    }

    /// The generation the store holds session `id` under (None: not in the store).
    pub async fn generation(&self, id: &str) -> Result<Option<u64>, StoreError> {
        let mut conn = self.conn.clone();
        let key = Self::key(id);
        self.bounded("generation", conn.hget(key, "gen")).await
    }

    /// Forgets a closed session, if `generation` still owns it.
    pub async fn remove(&self, id: &str, generation: u64) -> Result<(), StoreError> {
        let mut conn = self.conn.clone();
        let mut call = self.remove.key(Self::key(id));
        call.arg(generation);
        let _: i64 = self.bounded("remove", call.invoke_async(&mut conn)).await?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::redacted;

    #[test]
    fn passwords_are_not_shown() {
        assert_eq!(
            redacted("redis://user:secret@host:6379/2"),
            "redis://user:***@host:6379/2"
        );
        assert_eq!(redacted("redis://:secret@host"), "redis://:***@host");
        assert_eq!(redacted("redis://host:6379"), "redis://host:6379");
    }
}
