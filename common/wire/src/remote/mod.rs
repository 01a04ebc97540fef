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
//! Who may join: every message of a remote actor carries a tag keyed with the run's
//! secret ([`secret`]), checked before anything in it is used; with `quic/` endpoints
//! both sides also show certificates of the run's CA ([`tls`]), and the link is
//! encrypted. Plain TCP (`tcp/`) authenticates messages but does not hide them: keep it
//! on a trusted network (see README).

#[cfg(not(feature = "remote"))]
mod absent;
#[cfg(feature = "remote")]
mod actor;
pub mod codec;
mod inbound;
pub mod keyfile;
#[cfg(feature = "remote")]
mod learner;
pub mod secret;
#[cfg(feature = "remote")]
mod session;
pub mod tls;

#[cfg(not(feature = "remote"))]
pub use absent::RemoteLearnerLink;
#[cfg(feature = "remote")]
pub use actor::{RemoteActorConfig, RemoteActorLink};
pub use inbound::{ListenLimits, RemoteBatch, RemoteMessage, RemoteRefusals};
#[cfg(feature = "remote")]
pub use learner::RemoteLearnerLink;
pub use secret::{RunSecret, SecretError};
pub use tls::TlsFiles;

use std::time::Duration;

/// Whether this build has the Zenoh transport (the `remote` feature): without it the
/// remote actors' types are there but no session can be opened.
pub const AVAILABLE: bool = cfg!(feature = "remote");

/// Shortest lease a session may ask for.
pub const MIN_LEASE: Duration = Duration::from_millis(100);
/// Longest lease a session may ask for.
pub const MAX_LEASE: Duration = Duration::from_secs(3600);
/// The lease unless asked otherwise: a dead peer is noticed within about a second.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(1);

/// Where a Zenoh session listens or connects, how soon a silent peer counts as gone,
/// and what admits a peer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemoteConfig {
    /// `tcp/HOST:PORT` or `quic/HOST:PORT` (checked by [`check_endpoint`]).
    pub endpoint: String,
    /// A link that carries nothing (not even keep-alives) for this long is closed, and
    /// the peers on it count as gone.
    pub lease: Duration,
    /// Certificates and key, exactly for a `quic/` endpoint ([`check_security`]).
    pub tls: Option<TlsFiles>,
    /// The run's secret, which keys the tag of every message of a remote actor.
    pub secret: RunSecret,
}

/// Checks that `endpoint` is `tcp/HOST:PORT` or `quic/HOST:PORT` with a host and a port
/// (never port 0, which no actor could be told), so that a typo gets a clear message, not
/// Zenoh's.
pub fn check_endpoint(endpoint: &str, listening: bool) -> Result<(), String> {
    if endpoint.starts_with("tls/") {
        return Err(format!(
            "'{endpoint}': Zenoh's tls/ link is not offered, as it reads and writes one TLS connection from two threads at once and drops links under load (eclipse-zenoh/zenoh#2557); quic/HOST:PORT is TLS 1.3 with the same certificates"
        ));
    }
    let Some(address) = endpoint
        .strip_prefix("tcp/")
        .or_else(|| endpoint.strip_prefix("quic/"))
    else {
        return Err(format!(
            "'{endpoint}' is not tcp/HOST:PORT or quic/HOST:PORT (the transports built in)"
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
        Ok(0) if listening => Err(format!(
            "'{endpoint}': port 0 would listen on a port chosen by the system, which the actors' --connect could not name: give the port to listen on"
        )),
        Ok(0) => Err(format!("'{endpoint}': port 0 is not a port to connect to")),
        Ok(_) => Ok(()),
        Err(_) => Err(format!("'{endpoint}': '{port}' is not a port (0-65535)")),
    }
}

/// Checks that TLS files are given exactly for a `quic/` endpoint, and are there.
pub fn check_security(endpoint: &str, tls: Option<&TlsFiles>) -> Result<(), String> {
    match (endpoint.starts_with("quic/"), tls) {
        (true, Some(files)) => files.check(),
        (true, None) => Err(format!(
            "'{endpoint}' is TLS: give --tls-ca, --tls-cert and --tls-key (learner tls-certs makes a set)"
        )),
        (false, Some(_)) => Err(format!(
            "--tls-ca, --tls-cert and --tls-key need a quic/HOST:PORT endpoint, not '{endpoint}'"
        )),
        (false, None) => Ok(()),
    }
}

/// Whether a plain TCP `endpoint` can be reached from other hosts (anything but a
/// loopback address or `localhost`): the learner warns that its traffic is readable.
pub fn exposed_in_clear(endpoint: &str) -> bool {
    let Some(address) = endpoint.strip_prefix("tcp/") else {
        return false;
    };
    let host = address
        .rsplit_once(':')
        .map_or(address, |(host, _)| host)
        .trim_start_matches('[')
        .trim_end_matches(']');
    let loopback = host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback());
    !loopback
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked_before_zenoh_sees_them() {
        for ok in [
            "tcp/127.0.0.1:7447",
            "tcp/host-a.lan:1",
            "tcp/[::1]:7447",
            "quic/host-a.lan:7447",
        ] {
            assert_eq!(check_endpoint(ok, false), Ok(()), "{ok}");
        }
        assert!(check_endpoint("tcp/0.0.0.0:0", true).is_err());
        for bad in [
            "127.0.0.1:7447",
            "udp/127.0.0.1:7447",
            "tls/127.0.0.1:7447",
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
    fn plain_tcp_beyond_loopback_is_exposed_and_tls_needs_its_files() {
        for exposed in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "tcp/10.0.0.2:1",
            "tcp/host-a:1",
        ] {
            assert!(exposed_in_clear(exposed), "{exposed}");
        }
        for private in [
            "tcp/127.0.0.1:0",
            "tcp/[::1]:7447",
            "tcp/localhost:1",
            "quic/0.0.0.0:1",
        ] {
            assert!(!exposed_in_clear(private), "{private}");
        }
        assert!(check_security("quic/0.0.0.0:1", None).is_err());
        assert!(check_security("tcp/0.0.0.0:1", None).is_ok());
        let files = TlsFiles {
            ca: "ca.pem".into(),
            cert: "c.pem".into(),
            key: "k.pem".into(),
        };
        assert!(check_security("tcp/0.0.0.0:1", Some(&files)).is_err());
    }

    #[test]
    fn leases_are_bounded() {
        assert!(check_lease(DEFAULT_LEASE).is_ok());
        assert!(check_lease(Duration::from_millis(99)).is_err());
        assert!(check_lease(Duration::from_secs(3601)).is_err());
    }
}
