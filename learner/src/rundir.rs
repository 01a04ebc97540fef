//! A run directory: where every run writes its resolved config, per-episode CSVs and
//! metrics, so that results can be inspected and compared after the fact.

use std::fs::{self, File};
use std::io::{BufWriter, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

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

/// Why a run directory could not be opened for a run.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// The directory (or the file at its path) could not be made or locked.
    #[error(transparent)]
    Io(#[from] IoError),
    /// It already holds a run, which a new one would overwrite.
    #[error("{} already holds a run", .0.display())]
    HoldsRun(PathBuf),
    /// Another process is using it.
    #[error("{} is in use by another process (it holds the directory's lock)", .0.display())]
    Locked(PathBuf),
    /// There is no run to continue.
    #[error("{} holds no run", .0.display())]
    Missing(PathBuf),
}

/// Files whose presence means a directory holds a run.
const RUN_FILES: [&str; 7] = [
    "config.json",
    "metrics.json",
    "episodes.csv",
    "evals.csv",
    "checkpoint.safetensors",
    "best.safetensors",
    "sweep.json",
];

/// The lock file a directory in use holds.
const LOCK_FILE: &str = ".lock";

/// What a new run does to a directory that already holds one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Existing {
    /// Refuse it.
    Refuse,
    /// Remove the old run's files first (an explicit choice of the user).
    Replace,
}

/// An open run directory, locked (an exclusive `flock` on its `.lock` file) for as long
/// as any clone of it lives.
#[derive(Debug, Clone)]
pub struct RunDir {
    path: PathBuf,
    _lock: Arc<File>,
    /// What was there before this process opened it, for [`RunDir::undo_start`].
    before: Arc<Before>,
}

/// A directory's state before a run opened it.
#[derive(Debug)]
enum Before {
    /// It did not exist.
    Absent,
    /// It held these entries.
    Entries(std::collections::BTreeSet<std::ffi::OsString>),
    /// It could not be listed: nothing is ever removed from it.
    Unknown,
}

impl RunDir {
    /// Creates `path` (and its parents) and locks it: a directory whose runs are managed
    /// by the caller (a sweep's or a comparison's, which resume run by run).
    pub fn create(path: &Path) -> Result<Self, RunDirError> {
        let before = match fs::read_dir(path) {
            Ok(entries) => Before::Entries(
                entries
                    .filter_map(|e| e.ok())
                    .map(|e| e.file_name())
                    .collect(),
            ),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Before::Absent,
            Err(_) => Before::Unknown,
        };
        fs::create_dir_all(path).map_err(IoError::at("creating the run directory", path))?;
        let lock = match lock(path) {
            Ok(lock) => lock,
            Err(e) => {
                if matches!(before, Before::Absent) {
                    let _ = fs::remove_dir_all(path);
                }
                return Err(e);
            }
        };
        Ok(Self {
            path: path.to_path_buf(),
            _lock: Arc::new(lock),
            before: Arc::new(before),
        })
    }

    /// Removes what this process added to the directory (the directory itself, if it
    /// made it): for a start that was refused before its run began, which leaves
    /// nothing behind (no lock file, no fresh run secret, no empty event file). Files
    /// that were there before are kept.
    pub fn undo_start(&self) {
        match &*self.before {
            Before::Unknown => {}
            Before::Absent => {
                let _ = fs::remove_dir_all(&self.path);
            }
            Before::Entries(kept) => {
                let Ok(entries) = fs::read_dir(&self.path) else {
                    return;
                };
                for e in entries.filter_map(|e| e.ok()) {
                    if kept.contains(&e.file_name()) {
                        continue;
                    }
                    let p = e.path();
                    let _ = if p.is_dir() {
                        fs::remove_dir_all(&p)
                    } else {
                        fs::remove_file(&p)
                    };
                }
            }
        }
    }

    /// Creates and locks `path` for a new run; a directory that already holds a run is
    /// refused, or its run's files are removed first with [`Existing::Replace`].
    pub fn create_new(path: &Path, existing: Existing) -> Result<Self, RunDirError> {
        let dir = Self::create(path)?;
        let held: Vec<PathBuf> = RUN_FILES
            .iter()
            .map(|f| path.join(f))
            .filter(|p| p.exists())
            .collect();
        if !held.is_empty() {
            if existing == Existing::Refuse {
                dir.undo_start();
                return Err(RunDirError::HoldsRun(path.to_path_buf()));
            }
            for f in held {
                fs::remove_file(&f).map_err(IoError::at("removing the old run's", &f))?;
            }
        }
        Ok(dir)
    }

    /// Opens and locks the existing run in `path`.
    pub fn open_existing(path: &Path) -> Result<Self, RunDirError> {
        if !path.join("config.json").is_file() {
            return Err(RunDirError::Missing(path.to_path_buf()));
        }
        Self::create(path)
    }

    /// A default location under `runs/` that a person can read: `<what>-seed<S>-<UTC
    /// date>-<time>` (e.g. `runs/cartpole-ipc-per-seed0-20261218-204107`), with `-2`,
    /// `-3`... appended while the name is taken, so a run started in the same second
    /// gets its own directory.
    pub fn default_path(what: &str, seed: u64) -> PathBuf {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let base = format!("{what}-seed{seed}-{}", utc_stamp(secs));
        let runs = PathBuf::from("runs");
        let free = (1u32..=10_000)
            .map(|n| match n {
                1 => runs.join(&base),
                n => runs.join(format!("{base}-{n}")),
            })
            .find(|p| fs::symlink_metadata(p).is_err());
        // Ten thousand runs in one second: the first name, which the run then refuses.
        free.unwrap_or_else(|| runs.join(&base))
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
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = self
            .path
            .join(format!(".{name}.{}.{n}.tmp", std::process::id()));
        let path = self.path.join(name);
        let written = (|| {
            let mut f = BufWriter::new(File::create(&tmp)?);
            fill(&mut f)?;
            f.into_inner().map_err(|e| e.into_error())?.sync_all()
        })();
        if let Err(e) = written {
            let _ = fs::remove_file(&tmp);
            return Err(IoError::new("writing", &tmp, e));
        }
        if let Err(e) = fs::rename(&tmp, &path) {
            let _ = fs::remove_file(&tmp);
            return Err(IoError::new("renaming into place", &path, e));
        }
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
        let mut csv = CsvWriter::new(file, path, header.len(), 0);
        csv.pending.extend_from_slice(header.join(",").as_bytes());
        csv.pending.push(b'\n');
        csv.flush()?;
        Ok(csv)
    }

    /// Reads the CSV file `name` of a run to continue: it must exist with exactly
    /// `header` and at least `rows` data rows (the checkpoint's count). Nothing is
    /// written: a damaged file refuses the resume before any file changes.
    pub fn csv_kept(&self, name: &str, header: &[&str], rows: u64) -> Result<KeptCsv, DamagedFile> {
        let path = self.path.join(name);
        let damaged = |problem: String| DamagedFile {
            path: path.clone(),
            problem,
        };
        let text = fs::read_to_string(&path).map_err(|e| damaged(e.to_string()))?;
        let mut lines = text.lines();
        let want = header.join(",");
        if lines.next() != Some(want.as_str()) {
            return Err(damaged(format!("it does not start with the header {want}")));
        }
        let kept: Vec<String> = lines
            .take(rows.min(usize::MAX as u64) as usize)
            .map(str::to_string)
            .collect();
        if (kept.len() as u64) < rows {
            return Err(damaged(format!(
                "it has {} rows, the checkpoint counted {rows}",
                kept.len()
            )));
        }
        Ok(KeptCsv {
            name: name.to_string(),
            header: want,
            rows: kept,
            columns: header.len(),
        })
    }

    /// Rewrites `kept`'s file with its header and kept rows only (rows written after the
    /// checkpoint are cut) and opens it for appending.
    pub fn csv_continue(&self, kept: KeptCsv) -> Result<CsvWriter, IoError> {
        let KeptCsv {
            name,
            header,
            rows,
            columns,
        } = kept;
        let path = self.write_atomically(&name, |f| {
            writeln!(f, "{header}")?;
            rows.iter().try_for_each(|line| writeln!(f, "{line}"))
        })?;
        let file = fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(IoError::at("opening", &path))?;
        let len = file
            .metadata()
            .map_err(IoError::at("reading", &path))?
            .len();
        Ok(CsvWriter::new(file, path, columns, len))
    }
}

/// A CSV file of a run to continue, read and checked, not yet rewritten.
#[derive(Debug)]
pub struct KeptCsv {
    name: String,
    header: String,
    rows: Vec<String>,
    columns: usize,
}

/// A run file that cannot be continued (missing, or not what its checkpoint counted):
/// the user's to fix or to start afresh (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("cannot continue {}: {problem}", path.display())]
pub struct DamagedFile {
    /// The file.
    pub path: PathBuf,
    /// What is wrong with it.
    pub problem: String,
}

/// Takes the exclusive lock of directory `path`.
fn lock(path: &Path) -> Result<File, RunDirError> {
    let file_path = path.join(LOCK_FILE);
    let file = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&file_path)
        .map_err(IoError::at("opening the lock", &file_path))?;
    // SAFETY: flock on the descriptor of a file this function owns.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::WouldBlock {
            return Err(RunDirError::Locked(path.to_path_buf()));
        }
        return Err(IoError::new("locking", &file_path, e).into());
    }
    Ok(file)
}

/// A float written as the shortest text that reads back to it, in scientific notation
/// when it is very small or very large (1e-300, not three hundred zeros).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Short(pub f64);

impl std::fmt::Display for Short {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let a = self.0.abs();
        if a != 0.0 && a.is_finite() && !(1e-5..1e16).contains(&a) {
            write!(f, "{:e}", self.0)
        } else {
            write!(f, "{}", self.0)
        }
    }
}

/// Seconds with four decimals, as `{:.4}` writes them, through integer arithmetic:
/// fixed-precision float formatting showed in the learner's profile when it ingests
/// tens of thousands of short episodes a second.
pub struct Seconds(pub f64);

impl std::fmt::Display for Seconds {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.0;
        if (0.0..1e12).contains(&s) {
            let tenths_of_ms = (s * 1e4).round() as u64;
            write!(f, "{}.{:04}", tenths_of_ms / 10_000, tenths_of_ms % 10_000)
        } else {
            write!(f, "{s:.4}")
        }
    }
}

/// Longest a written row waits in the buffer: a run's CSVs show its progress (to `tail
/// -f`, a plot, a test) while it goes, however slowly rows fill the buffer.
pub const CSV_FLUSH_EVERY: Duration = Duration::from_millis(200);

/// Bytes of rows held before they are written whatever the interval.
const CSV_BUFFER: usize = 64 * 1024;

/// A buffered CSV file of numeric rows, flushed at least every [`CSV_FLUSH_EVERY`] of
/// rows. The file holds whole rows only: a write that fails part way (a full disk) is
/// cut back to the last whole row before the error is returned.
#[derive(Debug)]
pub struct CsvWriter {
    file: File,
    /// Whole rows not yet written.
    pending: Vec<u8>,
    /// Bytes of the file that are whole rows.
    committed: u64,
    path: PathBuf,
    columns: usize,
    /// When the buffer was last written out.
    flushed: Instant,
}

impl CsvWriter {
    fn new(file: File, path: PathBuf, columns: usize, committed: u64) -> Self {
        Self {
            file,
            pending: Vec::with_capacity(CSV_BUFFER),
            committed,
            path,
            columns,
            flushed: Instant::now(),
        }
    }

    /// Appends one row; every field is written with its `Display` form.
    pub fn row(&mut self, fields: &[&dyn std::fmt::Display]) -> Result<(), IoError> {
        debug_assert_eq!(fields.len(), self.columns);
        for (i, f) in fields.iter().enumerate() {
            if i > 0 {
                self.pending.push(b',');
            }
            // Writing into a vector cannot fail.
            let _ = write!(self.pending, "{f}");
        }
        self.pending.push(b'\n');
        if self.pending.len() >= CSV_BUFFER || self.flushed.elapsed() >= CSV_FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes buffered rows to the file; on a failure the file is cut back to its last
    /// whole row.
    pub fn flush(&mut self) -> Result<(), IoError> {
        self.flushed = Instant::now();
        if self.pending.is_empty() {
            return Ok(());
        }
        match self.file.write_all(&self.pending) {
            Ok(()) => {
                self.committed += self.pending.len() as u64;
                self.pending.clear();
                Ok(())
            }
            Err(e) => {
                let _ = self.file.set_len(self.committed);
                let _ = self.file.seek(std::io::SeekFrom::Start(self.committed));
                Err(IoError::new("writing", &self.path, e))
            }
        }
    }
}

impl Drop for CsvWriter {
    fn drop(&mut self) {
        let _ = self.flush();
    }
}

/// `YYYYMMDD-HHMMSS` in UTC of `secs` since the Unix epoch (the civil calendar from a
/// day count, as in Howard Hinnant's `civil_from_days`).
fn utc_stamp(secs: u64) -> String {
    let (days, rest) = (secs / 86_400, secs % 86_400);
    let z = days + 719_468;
    let era = z / 146_097;
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + u64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rest / 3600,
        rest % 3600 / 60,
        rest % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps_are_calendar_dates() {
        assert_eq!(super::utc_stamp(0), "19700101-000000");
        assert_eq!(super::utc_stamp(951_782_400), "20000229-000000");
        assert_eq!(super::utc_stamp(1_797_624_344), "20261218-200544");
        assert_eq!(super::utc_stamp(4_102_444_799), "20991231-235959");
    }

    fn scratch(tag: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("dqn-rundir-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        p
    }

    #[test]
    fn a_directory_in_use_is_refused_until_released() {
        let p = scratch("lock");
        let a = RunDir::create(&p).expect("first");
        assert!(matches!(RunDir::create(&p), Err(RunDirError::Locked(_))));
        drop(a);
        assert!(RunDir::create(&p).is_ok());
        let _ = fs::remove_dir_all(&p);
    }

    #[test]
    fn rows_reach_the_file_while_a_run_goes() {
        let p = scratch("flush");
        let d = RunDir::create(&p).expect("dir");
        let mut csv = d.csv("rows.csv", &["a", "b"]).expect("csv");
        let lines = || {
            fs::read_to_string(p.join("rows.csv"))
                .expect("readable")
                .lines()
                .count()
        };
        assert_eq!(lines(), 1, "the header is written at once");
        csv.row(&[&1, &2]).expect("row");
        // A few bytes, far from filling the buffer: held until the flush interval.
        assert_eq!(lines(), 1);
        std::thread::sleep(CSV_FLUSH_EVERY);
        csv.row(&[&3, &4]).expect("row");
        assert_eq!(lines(), 3, "header and both rows are on disk");
        csv.row(&[&5, &6]).expect("row");
        drop(csv);
        assert_eq!(lines(), 4, "dropping the writer writes what it held");
        let _ = fs::remove_dir_all(&p);
    }

    #[test]
    fn undoing_a_start_removes_only_what_it_added() {
        let p = scratch("undo");
        let d = RunDir::create(&p).expect("new dir");
        fs::write(p.join("run-secret"), "x").expect("write");
        d.undo_start();
        assert!(!p.exists(), "a directory the start made goes whole");
        fs::create_dir_all(&p).expect("mkdir");
        fs::write(p.join("notes.txt"), "mine").expect("write");
        let d = RunDir::create(&p).expect("existing dir");
        fs::write(p.join("run-secret"), "x").expect("write");
        fs::create_dir(p.join("tb")).expect("mkdir");
        d.undo_start();
        let left: Vec<_> = fs::read_dir(&p)
            .expect("dir")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(left, vec![std::ffi::OsString::from("notes.txt")]);
        let _ = fs::remove_dir_all(&p);
    }

    #[test]
    fn a_run_is_never_overwritten_by_accident() {
        let p = scratch("holds");
        let d = RunDir::create_new(&p, Existing::Refuse).expect("empty");
        d.write_json("config.json", &1).expect("writes");
        drop(d);
        assert!(matches!(
            RunDir::create_new(&p, Existing::Refuse),
            Err(RunDirError::HoldsRun(_))
        ));
        let d = RunDir::create_new(&p, Existing::Replace).expect("replaced");
        assert!(!p.join("config.json").exists());
        drop(d);
        assert!(matches!(
            RunDir::open_existing(&p),
            Err(RunDirError::Missing(_))
        ));
        let _ = fs::remove_dir_all(&p);
    }

    #[test]
    fn short_floats_read_back_and_stay_short() {
        for v in [
            0.0,
            1.0,
            0.02,
            0.36787944117144233,
            1e-300,
            4.9e-324,
            123456.5,
            1e20,
        ] {
            let text = Short(v).to_string();
            assert!(text.len() <= 24, "{text}");
            assert_eq!(text.parse::<f64>().expect("parses"), v);
        }
        assert_eq!(Short(0.02).to_string(), "0.02");
        assert_eq!(Short(1e-300).to_string(), "1e-300");
    }

    #[test]
    fn seconds_are_written_as_four_decimals_would_be() {
        for v in [
            0.0,
            0.00004,
            0.00006,
            1.5,
            2.71234,
            59.99996,
            86400.123456,
            1e13,
            -2.5,
        ] {
            let ours = Seconds(v).to_string();
            let theirs = format!("{v:.4}");
            let diff = (ours.parse::<f64>().expect("parses") - v).abs();
            assert!(diff <= 0.00005 + 1e-12, "{ours} for {v}");
            assert_eq!(ours.len(), theirs.len(), "{ours} vs {theirs}");
        }
        assert_eq!(Seconds(1.5).to_string(), "1.5000");
        assert_eq!(Seconds(59.99996).to_string(), "60.0000");
    }

    #[test]
    fn a_failed_write_leaves_no_temporary_file() {
        let p = scratch("tmp");
        let d = RunDir::create(&p).expect("dir");
        let e = d.write_atomically("x.json", |_| Err(std::io::Error::other("disk full")));
        assert!(e.is_err());
        let left: Vec<_> = fs::read_dir(&p)
            .expect("listing")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n != LOCK_FILE)
            .collect();
        assert!(left.is_empty(), "{left:?}");
        let _ = fs::remove_dir_all(&p);
    }
}
