//! The run secret: 32 random bytes that a learner keeps in its run directory (mode
//! 0600) and that its remote actors are given as a file. Every message a remote actor
//! sends carries an HMAC-SHA3-256 tag keyed with it, so that a peer that reached the
//! learner's port (even with a valid TLS certificate) but does not hold the run's secret
//! cannot claim a slot or put a transition into replay. The secret itself never goes on
//! the wire, not even over plain TCP.

use super::keyfile::{self, Access, KeyFileError};
use hmac::{Hmac, Mac};
use rand::TryRng;
use sha3::Sha3_256;
use std::fs::OpenOptions;
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// Bytes of a tag at the end of every remote actor's message.
pub const TAG_LEN: usize = 32;
/// Bytes of a secret.
const SECRET_LEN: usize = 32;

/// Why a run secret could not be made, read or written.
#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    /// Writing the file failed.
    #[error("run secret {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The file is not a readable regular file of a secret's size.
    #[error("run secret {path}: {source}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        source: KeyFileError,
    },
    /// The file holds no secret of this format.
    #[error(
        "run secret {path}: not {SECRET_LEN} bytes in hex on one line (a learner writes it as run-secret in its run directory)"
    )]
    Format {
        /// The file.
        path: PathBuf,
    },
    /// Others than its owner may read the file.
    #[error("run secret {path}: mode {mode:o} lets others read it; chmod 600 it")]
    Exposed {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The operating system gave no randomness.
    #[error("no randomness for a run secret: {0}")]
    Random(String),
}

/// A run's secret (never printed: its `Debug` shows nothing of it).
#[derive(Clone, PartialEq, Eq)]
pub struct RunSecret([u8; SECRET_LEN]);

impl std::fmt::Debug for RunSecret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RunSecret(..)")
    }
}

impl RunSecret {
    /// A new secret from the operating system's randomness (not from `--seed`: a
    /// secret that a seed reproduces would be no secret).
    pub fn generate() -> Result<Self, SecretError> {
        let mut bytes = [0; SECRET_LEN];
        rand::rngs::SysRng
            .try_fill_bytes(&mut bytes)
            .map_err(|e| SecretError::Random(e.to_string()))?;
        Ok(Self(bytes))
    }

    /// Writes the secret to a new file at `path` (mode 0600), never over an existing one.
    pub fn write_new(&self, path: &Path) -> Result<(), SecretError> {
        let io = |source| SecretError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(path)
            .map_err(io)?;
        let hex: String = self.0.iter().map(|b| format!("{b:02x}")).collect();
        writeln!(file, "{hex}").map_err(io)?;
        file.sync_all().map_err(io)
    }

    /// Reads the secret at `path`: a regular file that only its owner may read (a FIFO
    /// or device there is refused at once, never waited on).
    pub fn read(path: &Path) -> Result<Self, SecretError> {
        let text = keyfile::read(path, Access::OwnerOnly).map_err(|e| match e {
            KeyFileError::Exposed(mode) => SecretError::Exposed {
                path: path.to_path_buf(),
                mode,
            },
            source => SecretError::Unreadable {
                path: path.to_path_buf(),
                source,
            },
        })?;
        Self::parse(text.trim_end_matches('\n')).ok_or_else(|| SecretError::Format {
            path: path.to_path_buf(),
        })
    }

    fn parse(hex: &str) -> Option<Self> {
        if hex.len() != 2 * SECRET_LEN || !hex.is_ascii() {
            return None;
        }
        let mut bytes = [0; SECRET_LEN];
        for (i, b) in bytes.iter_mut().enumerate() {
            *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(Self(bytes))
    }

    fn mac(&self) -> Hmac<Sha3_256> {
        // An HMAC takes a key of any length: this cannot fail.
        <Hmac<Sha3_256> as Mac>::new_from_slice(&self.0).unwrap_or_else(|_| unreachable!())
    }

    /// Appends the tag of `message` to it.
    pub fn seal(&self, message: &mut Vec<u8>) {
        let mut mac = self.mac();
        mac.update(message);
        message.extend_from_slice(&mac.finalize().into_bytes());
    }

    /// The message that `sealed` carries, if its tag is this secret's (compared in
    /// constant time); `None` for a message sealed with another secret, or none.
    pub fn open<'a>(&self, sealed: &'a [u8]) -> Option<&'a [u8]> {
        let cut = sealed.len().checked_sub(TAG_LEN)?;
        let (message, tag) = sealed.split_at(cut);
        let mut mac = self.mac();
        mac.update(message);
        mac.verify_slice(tag).ok().map(|()| message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn only_the_same_secret_opens_a_sealed_message_and_any_change_breaks_it() {
        let (a, b) = (
            RunSecret::generate().unwrap(),
            RunSecret::generate().unwrap(),
        );
        assert_ne!(a, b);
        let mut sealed = b"a batch".to_vec();
        a.seal(&mut sealed);
        assert_eq!(sealed.len(), 7 + TAG_LEN);
        assert_eq!(a.open(&sealed), Some(&b"a batch"[..]));
        assert_eq!(b.open(&sealed), None);
        let mut flipped = sealed.clone();
        flipped[2] ^= 1;
        assert_eq!(a.open(&flipped), None);
        assert_eq!(a.open(&sealed[..TAG_LEN - 1]), None);
        assert_eq!(a.open(b"a batch"), None);
    }

    #[test]
    fn a_secret_file_is_private_never_overwritten_and_read_back_whole() {
        let dir = std::env::temp_dir().join(format!("dqn-secret-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run-secret");
        let _ = std::fs::remove_file(&path);
        let s = RunSecret::generate().unwrap();
        s.write_new(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(RunSecret::read(&path).unwrap(), s);
        assert!(matches!(
            RunSecret::generate().unwrap().write_new(&path),
            Err(SecretError::Io { .. })
        ));
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(
            RunSecret::read(&path),
            Err(SecretError::Exposed { mode: 0o644, .. })
        ));
        std::fs::write(&path, "abc\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(matches!(
            RunSecret::read(&path),
            Err(SecretError::Format { .. })
        ));
        assert!(format!("{s:?}").contains(".."));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
