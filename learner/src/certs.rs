//! A certificate set for remote actors over TLS: a CA, the learner's certificate (naming
//! the hosts actors connect to) and one actor certificate, each signed by the CA, as PEM
//! files, and a run secret to give learner and actors (`--run-secret-file`) before
//! either starts. Enough to try TLS on a private network; an organisation with its own CA gives
//! its files to `--tls-ca`, `--tls-cert` and `--tls-key` instead.

use dqn_wire::remote::RunSecret;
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
    /// `--out` is not a directory this process may write into.
    #[error("--out {}: {why}", dir.display())]
    Unwritable {
        /// The directory given.
        dir: PathBuf,
        /// Why it cannot be written into.
        why: String,
    },
    /// Making a key or a certificate failed.
    #[error("making a certificate: {0}")]
    Make(#[from] rcgen::Error),
    /// Writing a file failed.
    #[error(transparent)]
    Io(#[from] crate::rundir::IoError),
    /// The run secret could not be made or written.
    #[error(transparent)]
    Secret(dqn_wire::remote::SecretError),
}

impl CertError {
    /// True when the user's input is at fault (exit code 2).
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            Self::Host(_) | Self::NoHost | Self::Exists(_) | Self::Unwritable { .. }
        )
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
/// (created if needed; keys mode 0600), all or nothing: the set is written into a
/// staging directory inside `dir` and linked into place file by file, and a failure at
/// any point removes every file of it again. Refuses before writing anything if a file
/// of the set is there, or `dir` is not a directory it may write into. Returns the
/// paths written.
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
    check_out_dir(dir)?;
    let contents = make_set(hosts)?;
    let created = !dir.exists();
    std::fs::create_dir_all(dir).map_err(|e| CertError::Unwritable {
        dir: dir.to_path_buf(),
        why: e.to_string(),
    })?;
    let staging = dir.join(format!(".tls-certs-{}.partial", std::process::id()));
    let written = stage(&staging, &contents).and_then(|()| publish(&staging, &paths));
    let _ = std::fs::remove_dir_all(&staging);
    if written.is_err() && created {
        let _ = std::fs::remove_dir(dir);
    }
    written.map(|()| paths)
}

/// Refuses an `--out` that is a file, or a directory (or the nearest existing parent
/// of a new one) this process may not write into.
fn check_out_dir(dir: &Path) -> Result<(), CertError> {
    let unwritable = |why: &str| {
        Err(CertError::Unwritable {
            dir: dir.to_path_buf(),
            why: why.into(),
        })
    };
    let Some(existing) = dir
        .ancestors()
        .find(|a| a.as_os_str().is_empty() || a.exists())
    else {
        return Ok(());
    };
    let existing = if existing.as_os_str().is_empty() {
        Path::new(".")
    } else {
        existing
    };
    if !existing.is_dir() {
        return unwritable(&format!("{} is not a directory", existing.display()));
    }
    let Ok(c) = std::ffi::CString::new(existing.as_os_str().as_encoded_bytes()) else {
        return unwritable("the path holds a NUL byte");
    };
    // SAFETY: a valid NUL-terminated path.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } != 0 {
        return unwritable(&format!(
            "{} is not writable: {}",
            existing.display(),
            std::io::Error::last_os_error()
        ));
    }
    Ok(())
}

/// The PEM text of each file of [`FILES`] but the run secret, with its mode.
fn make_set(hosts: &[String]) -> Result<Vec<(String, u32)>, CertError> {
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
    Ok(vec![
        (ca_cert.pem(), 0o644),
        (ca_key.serialize_pem(), 0o600),
        (learner.pem(), 0o644),
        (learner_key.serialize_pem(), 0o600),
        (actor.pem(), 0o644),
        (actor_key.serialize_pem(), 0o600),
    ])
}

/// Writes the whole set, run secret included, into the new directory `staging`.
fn stage(staging: &Path, contents: &[(String, u32)]) -> Result<(), CertError> {
    std::fs::create_dir(staging).map_err(crate::rundir::IoError::at("creating", staging))?;
    for (name, (text, mode)) in FILES.iter().zip(contents) {
        write_new(&staging.join(name), text, *mode)?;
    }
    let secret = RunSecret::generate().map_err(CertError::Secret)?;
    secret
        .write_new(&staging.join(FILES[FILES.len() - 1]))
        .map_err(CertError::Secret)
}

/// Links every staged file to its place (a link never replaces a file), removing the
/// ones already placed if one fails.
fn publish(staging: &Path, paths: &[PathBuf]) -> Result<(), CertError> {
    for (i, (name, path)) in FILES.iter().zip(paths).enumerate() {
        if let Err(e) = std::fs::hard_link(staging.join(name), path) {
            for placed in &paths[..i] {
                let _ = std::fs::remove_file(placed);
            }
            return Err(if e.kind() == std::io::ErrorKind::AlreadyExists {
                CertError::Exists(path.clone())
            } else {
                crate::rundir::IoError::new("linking", path, e).into()
            });
        }
    }
    Ok(())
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
        let files = dqn_wire::remote::TlsFiles {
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
