//! A run directory: where every run writes its resolved config, per-episode CSVs and
//! metrics, so that results can be inspected and compared after the fact.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// A file-system operation that failed, with the path it failed on.
#[derive(Debug, thiserror::Error)]
#[error("{action} {}: {source}", path.display())]
pub struct IoError {
    /// What was being done ("creating", "writing", ...).
    pub action: &'static str,
    /// The file or directory.
    pub path: PathBuf,
    /// The operating system's error.
    #[source]
    pub source: std::io::Error,
}

impl IoError {
    /// A failure of `action` on `path`.
    pub fn new(action: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self {
            action,
            path: path.into(),
            source,
        }
    }

    /// A maker of failures of `action` on `path`, for `map_err`.
    pub fn at<'a>(
        action: &'static str,
        path: &'a Path,
    ) -> impl FnOnce(std::io::Error) -> Self + 'a {
        move |source| Self::new(action, path, source)
    }
}

/// Writes `contents` to `path` (a report beside the runs, rewritten whole each time).
pub fn write_file(path: &Path, contents: impl AsRef<[u8]>) -> Result<(), IoError> {
    fs::write(path, contents).map_err(IoError::at("writing", path))
}

/// An open run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// Creates `path` (and its parents) and returns it as a run directory.
    pub fn create(path: &Path) -> Result<Self, IoError> {
        fs::create_dir_all(path).map_err(IoError::at("creating the run directory", path))?;
        Ok(Self {
            path: path.to_path_buf(),
        })
    }

    /// A default location under `runs/` named after the command, the seed and the time.
    pub fn default_path(command: &str, seed: u64) -> PathBuf {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        PathBuf::from("runs").join(format!("{command}-seed{seed}-{stamp}"))
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the file `name` atomically: `fill` writes a temporary file, which is synced
    /// and renamed over `name`, and the directory is synced; a crash leaves the old file or
    /// the new one, never a mix. Returns the file's path.
    pub fn write_atomically(
        &self,
        name: &str,
        fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
    ) -> Result<PathBuf, IoError> {
        let tmp = self.path.join(format!(".{name}.tmp"));
        let path = self.path.join(name);
        let written = (|| {
            let mut f = BufWriter::new(File::create(&tmp)?);
            fill(&mut f)?;
            f.into_inner().map_err(|e| e.into_error())?.sync_all()
        })();
        written.map_err(IoError::at("writing", &tmp))?;
        fs::rename(&tmp, &path).map_err(IoError::at("renaming into place", &path))?;
        File::open(&self.path)
            .and_then(|d| d.sync_all())
            .map_err(IoError::at("syncing", &self.path))?;
        Ok(path)
    }

    /// Writes `value` as pretty JSON to `name`, atomically.
    pub fn write_json<T: serde::Serialize>(&self, name: &str, value: &T) -> Result<(), IoError> {
        self.write_atomically(name, |f| {
            serde_json::to_writer_pretty(&mut *f, value).map_err(std::io::Error::other)?;
            f.write_all(b"\n")
        })?;
        Ok(())
    }

    /// Creates the CSV file `name` with the given header row.
    pub fn csv(&self, name: &str, header: &[&str]) -> Result<CsvWriter, IoError> {
        let path = self.path.join(name);
        let file = File::create(&path).map_err(IoError::at("creating", &path))?;
        let mut out = BufWriter::new(file);
        writeln!(out, "{}", header.join(",")).map_err(IoError::at("writing", &path))?;
        Ok(CsvWriter {
            out,
            path,
            columns: header.len(),
        })
    }

    /// Reopens the CSV file `name` for appending after its first `rows` data rows (later
    /// rows are cut); the file must exist with exactly `header`.
    pub fn csv_continue(
        &self,
        name: &str,
        header: &[&str],
        rows: u64,
    ) -> Result<CsvWriter, IoError> {
        let path = self.path.join(name);
        let bad = |msg: String| {
            IoError::new(
                "continuing",
                &path,
                std::io::Error::new(std::io::ErrorKind::InvalidData, msg),
            )
        };
        let text = fs::read_to_string(&path).map_err(IoError::at("reading", &path))?;
        let mut lines = text.lines();
        let want = header.join(",");
        if lines.next() != Some(want.as_str()) {
            return Err(bad(format!("it does not start with the header {want}")));
        }
        let kept: Vec<&str> = lines.take(rows.min(usize::MAX as u64) as usize).collect();
        if (kept.len() as u64) < rows {
            return Err(bad(format!(
                "it has {} rows, the checkpoint counted {rows}",
                kept.len()
            )));
        }
        self.write_atomically(name, |f| {
            writeln!(f, "{want}")?;
            kept.iter().try_for_each(|line| writeln!(f, "{line}"))
        })?;
        let file = fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(IoError::at("opening", &path))?;
        Ok(CsvWriter {
            out: BufWriter::new(file),
            path,
            columns: header.len(),
        })
    }
}

/// A buffered CSV file of numeric rows.
#[derive(Debug)]
pub struct CsvWriter {
    out: BufWriter<File>,
    path: PathBuf,
    columns: usize,
}

impl CsvWriter {
    /// Appends one row; every field is written with its `Display` form.
    pub fn row(&mut self, fields: &[&dyn std::fmt::Display]) -> Result<(), IoError> {
        debug_assert_eq!(fields.len(), self.columns);
        let out = &mut self.out;
        (|| {
            for (i, f) in fields.iter().enumerate() {
                if i > 0 {
                    out.write_all(b",")?;
                }
                write!(out, "{f}")?;
            }
            out.write_all(b"\n")
        })()
        .map_err(IoError::at("writing", &self.path))
    }

    /// Flushes buffered rows to disk.
    pub fn flush(&mut self) -> Result<(), IoError> {
        self.out.flush().map_err(IoError::at("writing", &self.path))
    }
}
