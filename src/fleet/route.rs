//! Session → server assignment by rendezvous (highest-random-weight) hashing: every client
//! computes the same owner for a session key without coordination, and removing one server moves
//! only the sessions it owned (docs/serving.md#client-side-routing: tonic has no ring-hash balancer).

/// FNV-1a, 64-bit: stable across processes and Rust versions (std's hashers are not).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A final avalanche so weights of keys that differ in one byte are unrelated.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn weight(server: &str, key: &str) -> u64 {
    let mut buf = Vec::with_capacity(server.len() + key.len() + 1);
    buf.extend_from_slice(server.as_bytes());
    buf.push(0);
    buf.extend_from_slice(key.as_bytes());
    mix(fnv1a(&buf))
}

/// The index of the server in `servers` that owns `key` (None when there are none).
pub fn owner<S: AsRef<str>>(servers: &[S], key: &str) -> Option<usize> {
    preference(servers, key).first().copied()
}

/// Every server's index, the owner of `key` first, then the one that would own it without
/// the owner, and so on: where a session goes when its server is lost.
pub fn preference<S: AsRef<str>>(servers: &[S], key: &str) -> Vec<usize> {
    let mut ranked: Vec<(u64, usize)> = servers
        .iter()
        .enumerate()
        .map(|(i, s)| (weight(s.as_ref(), key), i))
        .collect();
    ranked.sort_unstable_by(|a, b| b.cmp(a));
    ranked.into_iter().map(|(_, i)| i).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_reference_values() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn owners_spread_and_only_the_removed_servers_keys_move() {
        let servers = ["http://a:1", "http://b:1", "http://c:1"];
        let keys: Vec<String> = (0..300).map(|i| format!("19-{i}")).collect();
        let before: Vec<usize> = keys.iter().map(|k| owner(&servers, k).unwrap()).collect();
        for s in 0..3 {
            let n = before.iter().filter(|&&o| o == s).count();
            assert!((60..=140).contains(&n), "server {s} owns {n} of 300");
        }
        let two = ["http://a:1", "http://c:1"];
        for (k, &b) in keys.iter().zip(&before) {
            let after = owner(&two, k).unwrap();
            if b != 1 {
                assert_eq!(two[after], servers[b], "key {k} moved needlessly");
            }
        }
        assert_eq!(owner::<&str>(&[], "x"), None);
    }

    #[test]
    fn the_next_preference_is_the_owner_once_the_first_is_gone() {
        let servers = ["http://a:1", "http://b:1", "http://c:1"];
        for i in 0..50 {
            let key = format!("20-{i}");
            let order = preference(&servers, &key);
            assert_eq!(order.len(), 3);
            assert_eq!(Some(order[0]), owner(&servers, &key));
            let rest: Vec<&str> = servers
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != order[0])
                .map(|(_, s)| *s)
                .collect();
            assert_eq!(
                rest[owner(&rest, &key).unwrap()],
                servers[order[1]],
                "key {key}"
            );
        }
    }
}
