//! Reading the small files that admit a peer (the run secret, a TLS key, certificates)
//! without trusting what sits at the path: a FIFO or a device there would block `open`
//! or `read` for ever (no signal, no timeout gets through), and a huge file would be read
//! whole. Opens without blocking, then takes only a regular file of a few kilobytes,
//! its permissions checked on the file that was opened, not on the path.

use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::Path;

/// Largest file read: a PEM chain or a secret is far smaller.
pub const MAX_LEN: u64 = 1 << 20;

/// Why such a file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    /// Opening or reading failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// A FIFO, socket, device or directory.
    #[error("not a regular file (a {0})")]
    NotRegular(&'static str),
    /// Longer than [`MAX_LEN`].
    #[error("{0} bytes: too large for a key or certificate file")]
    TooLarge(u64),
    /// Others than its owner may read it.
    #[error("mode {0:o} lets others read it; chmod 600 it")]
    Exposed(u32),
}

/// Who may read the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Anyone: a certificate.
    Public,
    /// Its owner only: a secret or private key.
    OwnerOnly,
}

/// The text of the regular file at `path`.
pub fn read(path: &Path, access: Access) -> Result<String, KeyFileError> {
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    let kind = meta.file_type();
    if !kind.is_file() {
        return Err(KeyFileError::NotRegular(kind_name(&meta)));
    }
    let mode = meta.mode() & 0o777;
    if access == Access::OwnerOnly && mode & 0o077 != 0 {
        return Err(KeyFileError::Exposed(mode));
    }
    if meta.len() > MAX_LEN {
        return Err(KeyFileError::TooLarge(meta.len()));
    }
    read_bounded(file)
}

fn read_bounded(file: File) -> Result<String, KeyFileError> {
    let mut text = String::new();
    let read = file.take(MAX_LEN + 1).read_to_string(&mut text)?;
    if read as u64 > MAX_LEN {
        return Err(KeyFileError::TooLarge(read as u64));
    }
    Ok(text)
}

fn kind_name(meta: &std::fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let kind = meta.file_type();
    if kind.is_dir() {
        "directory"
    } else if kind.is_fifo() {
        "FIFO"
    } else if kind.is_socket() {
        "socket"
    } else if kind.is_char_device() || kind.is_block_device() {
        "device"
    } else {
        "special file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn dir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("dqn-keyfile-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_fifo_is_refused_at_once_instead_of_blocking() {
        let d = dir("fifo");
        let fifo = d.join("secret");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path and a mode.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let start = std::time::Instant::now();
        assert!(matches!(
            read(&fifo, Access::OwnerOnly),
            Err(KeyFileError::NotRegular("FIFO"))
        ));
        assert!(start.elapsed() < std::time::Duration::from_secs(5));
        assert!(matches!(
            read(Path::new("/dev/zero"), Access::Public),
            Err(KeyFileError::NotRegular("device"))
        ));
        assert!(matches!(
            read(&d, Access::Public),
            Err(KeyFileError::NotRegular("directory"))
        ));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn private_files_must_be_private_and_small() {
        let d = dir("mode");
        let key = d.join("key.pem");
        std::fs::write(&key, "PRIVATE KEY-----\n").unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o640)).unwrap();
        assert!(matches!(
            read(&key, Access::OwnerOnly),
            Err(KeyFileError::Exposed(0o640))
        ));
        assert_eq!(read(&key, Access::Public).unwrap(), "PRIVATE KEY-----\n");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(read(&key, Access::OwnerOnly).is_ok());
        let big = d.join("big");
        std::fs::write(&big, vec![b'a'; MAX_LEN as usize + 1]).unwrap();
        assert!(matches!(
            read(&big, Access::Public),
            Err(KeyFileError::TooLarge(_))
        ));
        std::fs::remove_dir_all(&d).unwrap();
    }
}
