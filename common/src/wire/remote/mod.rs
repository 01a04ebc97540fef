//! The second transport: actors on other hosts reach the learner over Eclipse Zenoh
//! (TCP), while actors on the learner's host stay on zero-copy iceoryx2. The contract
//! is the one of the local transport, message for message: the same `#[repr(C)]`
//! messages as little-endian bytes ([`codec`]), slot claims, credits, lossless sequence
//! accounting, latest-wins weights. What a host boundary changes:
//!
//! - **Liveness** by Zenoh liveliness tokens, not by pids: the learner and every remote
//!   actor declare one; a token disappears when its process dies, its host goes down or
//!   the link is cut for longer than the lease ([`RemoteConfig::lease`]).
//! - **Late joiners** fetch the latest weights from a queryable; no message is kept for
//!   them in a queue.
//! - **Clocks** of two hosts are not comparable: remote latencies are round trips on the
//!   learner's clock.
//! - **Nothing blocks the transport's own threads**: received batches go to a bounded
//!   queue; a peer that sends past its credit finds it full and its extra batches are
//!   counted as lost (the sequence gap shows them).
//!
//! | key | direction | what |
//! |---|---|---|
//! | `dqn/<run>/batches/<index>` | actor -> learner | claims, batches, last messages; reliable, congestion control Block |
//! | `dqn/<run>/credits` | learner -> actors | [`super::Credits`]; latest wins (Drop under congestion: a cut link never blocks the learner), sent again every 50 ms |
//! | `dqn/<run>/weights` | learner -> actors | weights; latest wins (Drop under congestion); a queryable serves the latest to late joiners |
//! | `dqn/<run>/alive/learner` | learner | liveliness token |
//! | `dqn/<run>/alive/actor/<node>` | each actor | liveliness token, node id in hex |
//!
//! Plain TCP has no authentication or encryption: anyone who reaches the port can join
//! the run. Keep the port on a trusted network (see README).

mod actor;
pub mod codec;
mod learner;

pub use actor::{RemoteActorConfig, RemoteActorLink};
pub use learner::{RemoteBatch, RemoteLearnerLink, RemoteMessage};

use super::error::{WireError, remote};
use std::time::Duration;

/// Shortest lease a session may ask for.
pub const MIN_LEASE: Duration = Duration::from_millis(100);
/// Longest lease a session may ask for.
pub const MAX_LEASE: Duration = Duration::from_secs(3600);
/// The lease unless asked otherwise: a dead peer is noticed within about a second.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(1);

/// Where a Zenoh session listens or connects, and how soon a silent peer counts as gone.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemoteConfig {
    /// `tcp/HOST:PORT` (checked by [`check_endpoint`]).
    pub endpoint: String,
    /// A link that carries nothing (not even keep-alives) for this long is closed, and
    /// the peers on it count as gone.
    pub lease: Duration,
}

/// Checks that `endpoint` is `tcp/HOST:PORT` with a host and a port (0 only where
/// `listening`: any free port), so that a typo gets a clear message, not Zenoh's.
pub fn check_endpoint(endpoint: &str, listening: bool) -> Result<(), String> {
    let Some(address) = endpoint.strip_prefix("tcp/") else {
        return Err(format!(
            "'{endpoint}' is not tcp/HOST:PORT (only tcp is built in)"
        ));
    };
    let Some((host, port)) = address.rsplit_once(':') else {
        return Err(format!("'{endpoint}' has no :PORT"));
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let host_ok = !host.is_empty()
        && host
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '_'));
    if !host_ok {
        return Err(format!("'{endpoint}' has no usable host"));
    }
    match port.parse::<u16>() {
        Ok(0) if !listening => Err(format!("'{endpoint}': port 0 can only be listened on")),
        Ok(_) => Ok(()),
        Err(_) => Err(format!("'{endpoint}': '{port}' is not a port (0-65535)")),
    }
}

/// Checks a lease against [`MIN_LEASE`]..=[`MAX_LEASE`].
pub fn check_lease(lease: Duration) -> Result<(), String> {
    if (MIN_LEASE..=MAX_LEASE).contains(&lease) {
        Ok(())
    } else {
        Err(format!(
            "a lease of {:.3} s is not in [{}, {}] s",
            lease.as_secs_f64(),
            MIN_LEASE.as_secs_f64(),
            MAX_LEASE.as_secs_f64()
        ))
    }
}

/// The key expressions of one run.
pub(crate) mod keys {
    /// Batches of actor `index`.
    pub fn batches(run: &str, index: u32) -> String {
        format!("dqn/{run}/batches/{index}")
    }
    /// Every actor's batches.
    pub fn all_batches(run: &str) -> String {
        format!("dqn/{run}/batches/*")
    }
    /// The credits.
    pub fn credits(run: &str) -> String {
        format!("dqn/{run}/credits")
    }
    /// The weights.
    pub fn weights(run: &str) -> String {
        format!("dqn/{run}/weights")
    }
    /// The learner's liveliness token.
    pub fn learner_alive(run: &str) -> String {
        format!("dqn/{run}/alive/learner")
    }
    /// An actor's liveliness token.
    pub fn actor_alive(run: &str, node: u128) -> String {
        format!("dqn/{run}/alive/actor/{node:032x}")
    }
    /// Every actor's liveliness token.
    pub fn all_actors_alive(run: &str) -> String {
        format!("dqn/{run}/alive/actor/*")
    }
    /// The node id at the end of an actor's token key.
    pub fn node_of_token(key: &str) -> Option<u128> {
        let hex = key.rsplit('/').next()?;
        (hex.len() == 32)
            .then(|| u128::from_str_radix(hex, 16).ok())
            .flatten()
    }
}

/// A Zenoh configuration: `mode` (peer for the learner, client for actors) at
/// `endpoint` (listened on or connected to), scouting off (peers are named, never
/// discovered), the lease of `cfg`.
fn session_config(cfg: &RemoteConfig, listen: bool) -> Result<zenoh::Config, WireError> {
    let mut c = zenoh::Config::default();
    let lease_ms = cfg.lease.as_millis().to_string();
    let endpoints = format!("[\"{}\"]", cfg.endpoint);
    let settings: [(&str, &str); 7] = [
        ("mode", if listen { "\"peer\"" } else { "\"client\"" }),
        (
            if listen {
                "listen/endpoints"
            } else {
                "connect/endpoints"
            },
            &endpoints,
        ),
        ("scouting/multicast/enabled", "false"),
        ("scouting/gossip/enabled", "false"),
        ("transport/link/tx/lease", &lease_ms),
        // One try per open: the actor retries by itself, honouring its time budget and
        // signals.
        ("connect/timeout_ms", "0"),
        ("listen/timeout_ms", "0"),
    ];
    for (key, value) in settings {
        c.insert_json5(key, value)
            .map_err(remote("configuring the session", "zenoh"))?;
    }
    Ok(c)
}

/// Opens a Zenoh session for `cfg`, listening (the learner) or connecting (an actor).
fn open_session(cfg: &RemoteConfig, listen: bool) -> Result<zenoh::Session, WireError> {
    use zenoh::Wait;
    let config = session_config(cfg, listen)?;
    zenoh::open(config).wait().map_err(|e| WireError::Session {
        endpoint: cfg.endpoint.clone(),
        listening: listen,
        source: without_location(e),
    })
}

/// Zenoh's error without the source-file location it appends (" at /path/file.rs:N."),
/// which tells a user nothing.
fn without_location(e: zenoh::Error) -> zenoh::Error {
    let text = e.to_string();
    match text.find(" at /") {
        Some(cut) => text[..cut].trim_end().into(),
        None => e,
    }
}

/// The node id of a Zenoh session: its Zenoh id, as a number.
fn node_id(session: &zenoh::Session) -> u128 {
    u128::from_le_bytes(session.zid().to_le_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked_before_zenoh_sees_them() {
        for ok in ["tcp/127.0.0.1:7447", "tcp/host-a.lan:1", "tcp/[::1]:7447"] {
            assert_eq!(check_endpoint(ok, false), Ok(()), "{ok}");
        }
        assert_eq!(check_endpoint("tcp/0.0.0.0:0", true), Ok(()));
        for bad in [
            "127.0.0.1:7447",
            "udp/127.0.0.1:7447",
            "tcp/127.0.0.1",
            "tcp/:7447",
            "tcp/127.0.0.1:70000",
            "tcp/127.0.0.1:x",
            "tcp/a\"b:1",
            "tcp/127.0.0.1:0",
        ] {
            assert!(check_endpoint(bad, false).is_err(), "{bad}");
        }
    }

    #[test]
    fn leases_are_bounded_and_token_keys_name_their_node() {
        assert!(check_lease(DEFAULT_LEASE).is_ok());
        assert!(check_lease(Duration::from_millis(99)).is_err());
        assert!(check_lease(Duration::from_secs(3601)).is_err());
        let node = 0x0123_4567_89ab_cdef_fedc_ba98_7654_3210u128;
        assert_eq!(
            keys::node_of_token(&keys::actor_alive("r1", node)),
            Some(node)
        );
        assert_eq!(keys::node_of_token("dqn/r1/alive/actor/xyz"), None);
    }
}
