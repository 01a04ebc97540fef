//! Zenoh over QUIC (TLS 1.3) with mutual authentication: the learner and every remote actor show a
//! certificate signed by the run's CA and check the other's against it, so that only
//! holders of such a certificate reach the learner at all, and nobody on the way reads
//! or changes what goes over the link. Connections refused in the TLS handshake never
//! reach the application; the learner counts them from the warnings of Zenoh's TLS link,
//! and an actor reads why its connection failed from Zenoh's warnings
//! ([`ZenohWarnings`]).

use super::keyfile::{self, Access};
#[cfg(feature = "remote")]
use std::path::Path;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock, PoisonError};
use tracing_core::field::{Field, Visit};
use tracing_core::{Event, Level, Metadata};

/// The files of one side of a TLS link, all PEM.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The CA certificate the other side's certificate must be signed by.
    pub ca: PathBuf,
    /// This side's certificate (for the learner: naming the host actors connect to).
    pub cert: PathBuf,
    /// This side's private key.
    pub key: PathBuf,
}

impl TlsFiles {
    /// Checks that each file is there, a regular file, holds what it should, and that
    /// the private key is readable by its owner only (as the run secret must be), so
    /// that a wrong path gets a message naming the flag, not Zenoh's.
    pub fn check(&self) -> Result<(), String> {
        for (flag, path, marker, access) in [
            (
                "--tls-ca",
                &self.ca,
                "-----BEGIN CERTIFICATE-----",
                Access::Public,
            ),
            (
                "--tls-cert",
                &self.cert,
                "-----BEGIN CERTIFICATE-----",
                Access::Public,
            ),
            (
                "--tls-key",
                &self.key,
                "PRIVATE KEY-----",
                Access::OwnerOnly,
            ),
        ] {
            let text = keyfile::read(path, access)
                .map_err(|e| format!("{flag} {}: {e}", path.display()))?;
            if !text.contains(marker) {
                return Err(format!(
                    "{flag} {}: no PEM '{marker}' in it",
                    path.display()
                ));
            }
        }
        Ok(())
    }

    /// The Zenoh settings of a listening (learner) or connecting (actor) side.
    #[cfg(feature = "remote")]
    pub(crate) fn settings(&self, listen: bool) -> Result<Vec<(&'static str, String)>, String> {
        let (cert, key) = if listen {
            (
                "transport/link/tls/listen_certificate",
                "transport/link/tls/listen_private_key",
            )
        } else {
            (
                "transport/link/tls/connect_certificate",
                "transport/link/tls/connect_private_key",
            )
        };
        Ok(vec![
            (
                "transport/link/tls/root_ca_certificate",
                json_path(&self.ca)?,
            ),
            (cert, json_path(&self.cert)?),
            (key, json_path(&self.key)?),
            ("transport/link/tls/enable_mtls", "true".into()),
            ("transport/link/tls/verify_name_on_connect", "true".into()),
        ])
    }
}

/// `path` as a JSON string.
#[cfg(feature = "remote")]
fn json_path(path: &Path) -> Result<String, String> {
    let text = path
        .to_str()
        .ok_or_else(|| format!("{}: not UTF-8", path.display()))?;
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    Ok(out)
}

/// Connections the learner's Zenoh session refused in the TLS handshake of its QUIC
/// link (a peer without a certificate, or with one from another CA), as counted from
/// the warnings of Zenoh's QUIC link.
#[derive(Debug, Default)]
pub struct HandshakeRefusals {
    count: AtomicU64,
    first: Mutex<Option<String>>,
}

impl HandshakeRefusals {
    /// Connections refused so far.
    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    /// Why the first was refused, in Zenoh's words.
    pub fn first(&self) -> Option<String> {
        self.first
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

/// What Zenoh warned about that the application is not told otherwise: connections
/// refused in the TLS handshake on the listening side, why a connection failed on the connecting side.
#[derive(Debug, Default)]
pub struct ZenohWarnings {
    /// TLS connections refused (the learner's side).
    pub refused: HandshakeRefusals,
    last_connect_failure: Mutex<Option<String>>,
}

impl ZenohWarnings {
    /// Why the last attempt to connect failed, in Zenoh's words (e.g. a certificate of
    /// an unknown issuer): its error to the application says only that it failed.
    pub fn last_connect_failure(&self) -> Option<String> {
        self.last_connect_failure
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

static WARNINGS: OnceLock<Option<&'static ZenohWarnings>> = OnceLock::new();

/// This process's record of Zenoh's warnings, from the first call on; `None` when
/// another tracing subscriber was installed first (then nothing is recorded).
pub fn zenoh_warnings() -> Option<&'static ZenohWarnings> {
    *WARNINGS.get_or_init(|| {
        let warnings: &'static ZenohWarnings = Box::leak(Box::default());
        dqn_os::log::tap(wanted, Box::new(|event| record(warnings, event))).then_some(warnings)
    })
}

/// The targets of Zenoh's QUIC link, which refuses connections in the TLS handshake.
const SECURE_LINKS: [&str; 2] = ["zenoh_link_quic", "zenoh_link_commons::quic"];
/// The target of Zenoh's connection attempts.
const ORCHESTRATOR: &str = "zenoh::net::runtime::orchestrator";

fn wanted(m: &Metadata<'_>) -> bool {
    m.is_event()
        && *m.level() <= Level::WARN
        && (is_secure_link(m.target()) || m.target().starts_with(ORCHESTRATOR))
}

fn is_secure_link(target: &str) -> bool {
    SECURE_LINKS.iter().any(|t| target.starts_with(t))
}

/// Collects an event's message.
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

/// Zenoh's message without the hint it appends to every refused connection, which is
/// about file limits and misleads here.
fn without_hint(message: String) -> String {
    match message.find(" Hint:") {
        Some(cut) => message[..cut].trim_end_matches(['.', ' ']).to_string(),
        None => message,
    }
}

/// `message` without the source locations Zenoh appends to its errors
/// (" at /path/file.rs:N."), which tell a user nothing.
fn without_locations(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(at) = rest.find(" at /") {
        out.push_str(&rest[..at]);
        let tail = &rest[at + 5..];
        let end = tail
            .find(".rs:")
            .map(|i| {
                let digits = tail[i + 4..]
                    .find(|c: char| !c.is_ascii_digit())
                    .unwrap_or(tail.len() - i - 4);
                i + 4 + digits
            })
            .unwrap_or(tail.len());
        rest = &tail[end..];
        rest = rest.strip_prefix('.').unwrap_or(rest);
    }
    out.push_str(rest);
    out
}

/// Records one of the warnings [`ZenohWarnings`] keeps (warnings and errors of the QUIC
/// link and of connection attempts).
fn record(warnings: &ZenohWarnings, event: &Event<'_>) {
    let mut message = Message(String::new());
    event.record(&mut message);
    message.0 = without_locations(&message.0);
    let target = event.metadata().target();
    if is_secure_link(target) {
        let refused = &warnings.refused;
        refused.count.fetch_add(1, Ordering::Relaxed);
        let mut first = refused.first.lock().unwrap_or_else(PoisonError::into_inner);
        first.get_or_insert_with(|| without_hint(message.0));
    } else if message.0.starts_with("Unable to connect to ")
        && !message.0.starts_with("Unable to connect to any of")
    {
        *warnings
            .last_connect_failure
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = Some(message.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_messages_lose_their_source_locations_and_hint() {
        assert_eq!(
            without_locations(
                "Unable to connect to tls/h:1! received fatal alert: DecryptError at /root/.cargo/x/zenoh-link-tls-1.10.2/src/unicast.rs:226."
            ),
            "Unable to connect to tls/h:1! received fatal alert: DecryptError"
        );
        assert_eq!(
            without_locations("a at /x.rs:1. then b at /y.rs:22"),
            "a then b"
        );
        assert_eq!(without_locations("nothing here"), "nothing here");
        for hinted in [
            "corrupt. Hint: increase the system open file limit.",
            "corrupt Hint: increase the system open file limit.",
        ] {
            assert_eq!(without_hint(hinted.into()), "corrupt");
        }
    }

    #[test]
    fn tls_files_are_checked_and_quoted_for_zenoh() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("dqn-tls-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cert = dir.join("a \"cert\".pem");
        std::fs::write(&cert, "-----BEGIN CERTIFICATE-----\n").unwrap();
        let key = dir.join("key.pem");
        std::fs::write(&key, "-----BEGIN PRIVATE KEY-----\n").unwrap();
        let files = TlsFiles {
            ca: cert.clone(),
            cert: cert.clone(),
            key: key.clone(),
        };
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = files.check().unwrap_err();
        assert!(e.starts_with("--tls-key") && e.contains("chmod 600"), "{e}");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(files.check(), Ok(()));
        #[cfg(feature = "remote")]
        {
            let settings = files.settings(true).unwrap();
            assert!(
                settings[1].1.ends_with("a \\\"cert\\\".pem\""),
                "{settings:?}"
            );
            assert_eq!(settings[1].0, "transport/link/tls/listen_certificate");
        }
        let swapped = TlsFiles {
            ca: cert.clone(),
            cert: key.clone(),
            key: cert,
        };
        let e = swapped.check().unwrap_err();
        assert!(e.starts_with("--tls-cert"), "{e}");
        let missing = TlsFiles {
            ca: dir.join("none.pem"),
            ..files
        };
        assert!(missing.check().unwrap_err().starts_with("--tls-ca"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
