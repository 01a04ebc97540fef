//! Zenoh sessions: the keys of a run, a session's configuration (mode, endpoint, lease,
//! TLS, message limit) and opening one.

use super::RemoteConfig;
use crate::error::{WireError, remote};

/// How long one try of an actor to open a session waits for the learner's answer.
const OPEN_TIMEOUT_MS: u64 = 2000;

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
/// discovered), the lease and TLS files of `cfg`, and at most `max_message` bytes in
/// one received message (larger ones Zenoh drops before reassembling them).
pub(crate) fn session_config(
    cfg: &RemoteConfig,
    listen: bool,
    max_message: Option<usize>,
) -> Result<zenoh::Config, WireError> {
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
    let mut extra = match &cfg.tls {
        Some(files) => files.settings(listen).map_err(|e| WireError::Session {
            endpoint: cfg.endpoint.clone(),
            listening: listen,
            source: e.into(),
        })?,
        None => Vec::new(),
    };
    if let Some(bytes) = max_message {
        extra.push(("transport/link/rx/max_message_size", bytes.to_string()));
    }
    if !listen {
        // One try waits this long for the learner's answer (10 s by default): over QUIC
        // (UDP) a learner not yet listening never refuses, it is only silent.
        extra.push((
            "transport/unicast/open_timeout",
            OPEN_TIMEOUT_MS.to_string(),
        ));
    }
    for (key, value) in settings
        .into_iter()
        .chain(extra.iter().map(|(k, v)| (*k, v.as_str())))
    {
        c.insert_json5(key, value)
            .map_err(remote("configuring the session", "zenoh"))?;
    }
    Ok(c)
}

/// Opens a Zenoh session for `cfg`, listening (the learner) or connecting (an actor),
/// receiving messages of at most `max_message` bytes.
pub(crate) fn open_session(
    cfg: &RemoteConfig,
    listen: bool,
    max_message: Option<usize>,
) -> Result<zenoh::Session, WireError> {
    use zenoh::Wait;
    let config = session_config(cfg, listen, max_message)?;
    zenoh::open(config).wait().map_err(|e| WireError::Session {
        endpoint: cfg.endpoint.clone(),
        listening: listen,
        source: without_location(e),
    })
}

/// Zenoh's error without the source-file location it appends (" at /path/file.rs:N."),
/// which tells a user nothing.
pub(crate) fn without_location(e: zenoh::Error) -> zenoh::Error {
    let text = e.to_string();
    match text.find(" at /") {
        Some(cut) => text[..cut].trim_end().into(),
        None => e,
    }
}

/// The node id of a Zenoh session: its Zenoh id, as a number.
pub(crate) fn node_id(session: &zenoh::Session) -> u128 {
    u128::from_le_bytes(session.zid().to_le_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_keys_name_their_node() {
        let node = 0x0123_4567_89ab_cdef_fedc_ba98_7654_3210u128;
        assert_eq!(
            keys::node_of_token(&keys::actor_alive("r1", node)),
            Some(node)
        );
        assert_eq!(keys::node_of_token("dqn/r1/alive/actor/xyz"), None);
    }
}
