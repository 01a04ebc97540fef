//! A certificate set for remote actors over TLS: a CA, the learner's certificate (naming
//! the hosts actors connect to) and one actor certificate, each signed by the CA, as PEM
//! files, and a run secret to give learner and actors (`--run-secret-file`) before
//! either starts. Enough to try TLS on a private network; an organisation with its own CA gives
//! its files to `--tls-ca`, `--tls-cert` and `--tls-key` instead.

use dqn_common::wire::remote::RunSecret;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::fs::OpenOptions;
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// The files of a set, in the order they are written (the run secret last).
pub const FILES: [&str; 7] = [
    "ca.pem",
    "ca-key.pem",
    "learner.pem",
    "learner-key.pem",
    "actor.pem",
    "actor-key.pem",
    "run-secret",
];

/// Why a certificate set could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CertError {
    /// A host name is not one a certificate can name.
    #[error("'{0}' is not a host name or IP address")]
    Host(String),
    /// No host was given.
    #[error("the learner's certificate needs at least one host name or address")]
    NoHost,
    /// A file of the set is already there (a set is never overwritten).
    #[error(
        "{0} exists: a certificate set is never overwritten (choose another --out or remove it)"
    )]
    Exists(PathBuf),
    /// Making a key or a certificate failed.
    #[error("making a certificate: {0}")]
    Make(#[from] rcgen::Error),
    /// Writing a file failed.
    #[error(transparent)]
    Io(#[from] crate::rundir::IoError),
    /// The run secret could not be made or written.
    #[error(transparent)]
    Secret(dqn_common::wire::remote::SecretError),
}

impl CertError {
    /// True when the user's input is at fault (exit code 2).
    pub fn is_usage(&self) -> bool {
        matches!(self, Self::Host(_) | Self::NoHost | Self::Exists(_))
    }
}

/// Checks a host name or address for a certificate's subject alternative names.
fn check_host(host: &str) -> Result<(), CertError> {
    let ok = host.parse::<std::net::IpAddr>().is_ok()
        || (!host.is_empty()
            && host.len() <= 253
            && host.split('.').all(|l| {
                !l.is_empty()
                    && l.len() <= 63
                    && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
            }));
    if ok {
        Ok(())
    } else {
        Err(CertError::Host(host.to_string()))
    }
}

/// A leaf certificate's parameters: named `name`, for `hosts`, used as `usage`.
fn leaf(
    name: &str,
    hosts: Vec<String>,
    usage: ExtendedKeyUsagePurpose,
) -> Result<CertificateParams, CertError> {
    let mut p = CertificateParams::new(hosts)?;
    p.distinguished_name.push(DnType::CommonName, name);
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = vec![usage];
    Ok(p)
}

/// Writes a CA, a learner certificate for `hosts` and an actor certificate into `dir`
/// (created if needed; keys mode 0600); refuses before writing anything if a file of
/// the set is there. Returns the paths written.
pub fn create(dir: &Path, hosts: &[String]) -> Result<Vec<PathBuf>, CertError> {
    if hosts.is_empty() {
        return Err(CertError::NoHost);
    }
    for h in hosts {
        check_host(h)?;
    }
    let paths: Vec<PathBuf> = FILES.iter().map(|f| dir.join(f)).collect();
    if let Some(p) = paths.iter().find(|p| p.exists()) {
        return Err(CertError::Exists(p.clone()));
    }
    let ca_key = KeyPair::generate()?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    // A name of its own, so that a certificate of another set's CA is refused as of an
    // unknown issuer, not as a bad signature of a CA with the same name.
    let tag: String = ca_key.public_key_raw()[1..5]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    ca.distinguished_name
        .push(DnType::CommonName, format!("dqn-shm run CA {tag}"));
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key)?;
    let issuer = Issuer::new(ca, &ca_key);
    let learner_key = KeyPair::generate()?;
    let learner = leaf(
        "dqn-shm learner",
        hosts.to_vec(),
        ExtendedKeyUsagePurpose::ServerAuth,
    )?
    .signed_by(&learner_key, &issuer)?;
    let actor_key = KeyPair::generate()?;
    let actor = leaf(
        "dqn-shm actor",
        vec!["dqn-shm-actor".into()],
        ExtendedKeyUsagePurpose::ClientAuth,
    )?
    .signed_by(&actor_key, &issuer)?;
    std::fs::create_dir_all(dir).map_err(crate::rundir::IoError::at(
        "creating the certificate directory",
        dir,
    ))?;
    let contents = [
        (ca_cert.pem(), false),
        (ca_key.serialize_pem(), true),
        (learner.pem(), false),
        (learner_key.serialize_pem(), true),
        (actor.pem(), false),
        (actor_key.serialize_pem(), true),
    ];
    for (path, (text, private)) in paths.iter().zip(contents) {
        write_new(path, &text, if private { 0o600 } else { 0o644 })?;
    }
    let secret = RunSecret::generate().map_err(CertError::Secret)?;
    secret
        .write_new(&paths[FILES.len() - 1])
        .map_err(CertError::Secret)?;
    Ok(paths)
}

/// Writes `text` to a new file at `path` with `mode`.
fn write_new(path: &Path, text: &str, mode: u32) -> Result<(), crate::rundir::IoError> {
    let io = crate::rundir::IoError::at("writing", path);
    let mut f = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(io)?;
    f.write_all(text.as_bytes())
        .and_then(|()| f.sync_all())
        .map_err(crate::rundir::IoError::at("writing", path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_is_written_once_with_private_keys_and_bad_hosts_are_refused() {
        let dir = std::env::temp_dir().join(format!("dqn-certs-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let written = create(&dir, &["localhost".into(), "127.0.0.1".into()]).unwrap();
        assert_eq!(written.len(), FILES.len());
        use std::os::unix::fs::PermissionsExt;
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&dir.join("actor-key.pem")), 0o600);
        assert_eq!(mode(&dir.join("ca.pem")), 0o644);
        assert_eq!(mode(&dir.join("run-secret")), 0o600);
        assert!(RunSecret::read(&dir.join("run-secret")).is_ok());
        let files = dqn_common::wire::remote::TlsFiles {
            ca: dir.join("ca.pem"),
            cert: dir.join("learner.pem"),
            key: dir.join("learner-key.pem"),
        };
        assert_eq!(files.check(), Ok(()));
        assert!(matches!(
            create(&dir, &["localhost".into()]),
            Err(CertError::Exists(_))
        ));
        for bad in ["", "a b", "x..y", "-\"x"] {
            assert!(
                matches!(
                    create(&dir.join("other"), &[bad.into()]),
                    Err(CertError::Host(_))
                ),
                "{bad}"
            );
        }
        assert!(matches!(
            create(&dir.join("other"), &[]),
            Err(CertError::NoHost)
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
