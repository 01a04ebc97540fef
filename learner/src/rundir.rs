//! A run directory: where every run writes its resolved config, per-episode CSVs and
//! metrics, so that results can be inspected and compared after the fact.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Serialises a value through its `Display` form (used for schedule specs in JSON).
pub fn display<T: std::fmt::Display, S: serde::Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

/// Serialises a list through each item's `Display` form.
pub fn display_all<T: std::fmt::Display, S: serde::Serializer>(
    v: &[T],
    s: S,
) -> Result<S::Ok, S::Error> {
    s.collect_seq(v.iter().map(ToString::to_string))
}

/// Deserialises a value from its `FromStr` form (the inverse of [`display`]).
pub fn parse<'de, T, D>(d: D) -> Result<T, D::Error>
where
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
    D: serde::Deserializer<'de>,
{
    let s = <String as serde::Deserialize>::deserialize(d)?;
    s.parse().map_err(serde::de::Error::custom)
}

/// Deserialises a list from each item's `FromStr` form (the inverse of [`display_all`]).
pub fn parse_all<'de, T, D>(d: D) -> Result<Vec<T>, D::Error>
where
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
    D: serde::Deserializer<'de>,
{
    let v = <Vec<String> as serde::Deserialize>::deserialize(d)?;
    v.iter()
        .map(|s| s.parse().map_err(serde::de::Error::custom))
        .collect()
}

/// An open run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// Creates `path` (and its parents) and returns it as a run directory.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        fs::create_dir_all(path)?;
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
    ) -> std::io::Result<PathBuf> {
        let tmp = self.path.join(format!(".{name}.tmp"));
        let path = self.path.join(name);
        let mut f = BufWriter::new(File::create(&tmp)?);
        fill(&mut f)?;
        f.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        fs::rename(&tmp, &path)?;
        File::open(&self.path)?.sync_all()?;
        Ok(path)
    }

    /// Writes `value` as pretty JSON to `name`, atomically.
    pub fn write_json<T: serde::Serialize>(&self, name: &str, value: &T) -> std::io::Result<()> {
        self.write_atomically(name, |f| {
            serde_json::to_writer_pretty(&mut *f, value).map_err(std::io::Error::other)?;
            f.write_all(b"\n")
        })?;
        Ok(())
    }

    /// Creates the CSV file `name` with the given header row.
    pub fn csv(&self, name: &str, header: &[&str]) -> std::io::Result<CsvWriter> {
        let mut out = BufWriter::new(File::create(self.path.join(name))?);
        writeln!(out, "{}", header.join(","))?;
        Ok(CsvWriter {
            out,
            columns: header.len(),
        })
    }
}

impl RunDir {
    /// Reopens the CSV file `name` for appending after its first `rows` data rows (later
    /// rows are cut); the file must exist with exactly `header`.
    pub fn csv_continue(
        &self,
        name: &str,
        header: &[&str],
        rows: u64,
    ) -> std::io::Result<CsvWriter> {
        let path = self.path.join(name);
        let text = fs::read_to_string(&path)?;
        let mut lines = text.lines();
        let want = header.join(",");
        if lines.next() != Some(want.as_str()) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{} does not start with the header {want}", path.display()),
            ));
        }
        let kept: Vec<&str> = lines.take(rows as usize).collect();
        if (kept.len() as u64) < rows {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "{} has {} rows, the checkpoint counted {rows}",
                    path.display(),
                    kept.len()
                ),
            ));
        }
        self.write_atomically(name, |f| {
            writeln!(f, "{want}")?;
            kept.iter().try_for_each(|line| writeln!(f, "{line}"))
        })?;
        let file = fs::OpenOptions::new().append(true).open(&path)?;
        Ok(CsvWriter {
            out: BufWriter::new(file),
            columns: header.len(),
        })
    }
}

/// A buffered CSV file of numeric rows.
#[derive(Debug)]
pub struct CsvWriter {
    out: BufWriter<File>,
    columns: usize,
}

impl CsvWriter {
    /// Appends one row; every field is written with its `Display` form.
    pub fn row(&mut self, fields: &[&dyn std::fmt::Display]) -> std::io::Result<()> {
        debug_assert_eq!(fields.len(), self.columns);
        for (i, f) in fields.iter().enumerate() {
            if i > 0 {
                self.out.write_all(b",")?;
            }
            write!(self.out, "{f}")?;
        }
        self.out.write_all(b"\n")
    }

    /// Flushes buffered rows to disk.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}
