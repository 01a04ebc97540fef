//! TensorBoard event files: every run writes its scalars where `tensorboard --logdir`
//! finds them, under the tag names CleanRL uses (`charts/episodic_return`, ...).
//!
//! The format is TensorFlow's record file of `Event` protocol buffers: each record is its
//! length (u64, little-endian), the masked CRC-32C of the length, the bytes, and their
//! masked CRC-32C. The messages are the few fields of `tensorflow/core/util/event.proto`
//! and `summary.proto` that scalars need, encoded with prost.

use crate::rundir::IoError;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// `tensorflow.Event`: one record of an event file.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    wall_time: f64,
    /// The global step (env steps here).
    #[prost(int64, tag = "2")]
    step: i64,
    /// What the event holds.
    #[prost(oneof = "What", tags = "3, 5, 7")]
    what: Option<What>,
}

/// The part of `Event.what` that is written here.
#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    /// The file's first event: `brain.Event:2`.
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// Scalars.
    #[prost(message, tag = "5")]
    Summary(Summary),
    /// A (re)start of the run: TensorBoard drops the events of earlier files from its
    /// step on.
    #[prost(message, tag = "7")]
    SessionLog(SessionLog),
}

/// `tensorflow.SessionLog` with its status only.
#[derive(Clone, PartialEq, prost::Message)]
struct SessionLog {
    /// 1 is `START`.
    #[prost(int32, tag = "1")]
    status: i32,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<Value>,
}

/// `tensorflow.Summary.Value` with a `simple_value`. The value is one of a `oneof` in
/// TensorFlow's schema, so it is written even when it is 0 (as an optional field, which
/// prost always encodes when set): a plain proto3 float of 0 is left out of the
/// encoding, and TensorBoard then drops the whole point (a policy lag of 0 went missing).
#[derive(Clone, PartialEq, prost::Message)]
struct Value {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// TensorFlow's masked CRC-32C, so that a CRC of data holding CRCs stays well-behaved.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// An open event file; buffered, so a scalar costs a few hundred nanoseconds and the disk
/// is touched at [`EventWriter::flush`] (every evaluation, and at the end).
#[derive(Debug)]
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
    buf: Vec<u8>,
}

impl EventWriter {
    /// Creates a new event file in `dir`, named as TensorFlow 2 names them
    /// (`events.out.tfevents.<seconds>.<host>.<pid>.<n>`) so that a resumed run adds a
    /// file instead of overwriting one.
    pub fn create(dir: &Path) -> Result<Self, IoError> {
        static CREATED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = CREATED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let wall = now();
        let name = format!(
            "events.out.tfevents.{}.{}.{}.{n}",
            wall as u64,
            hostname(),
            std::process::id()
        );
        let path = dir.join(name);
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(IoError::at("creating", &path))?;
        let mut writer = Self {
            out: BufWriter::new(file),
            path,
            buf: Vec::with_capacity(256),
        };
        writer.write(&Event {
            wall_time: wall,
            step: 0,
            what: Some(What::FileVersion("brain.Event:2".into())),
        })?;
        Ok(writer)
    }

    /// Marks the restart of a run resumed from a checkpoint taken at env step `step`:
    /// TensorBoard then drops what earlier files logged past it (written after the
    /// checkpoint, and logged again now). The mark sits at `step + 1`, since TensorBoard
    /// drops every event at or past the mark's step, and what was logged at `step` itself
    /// (an evaluation due there, say) came before the checkpoint and is not logged again.
    pub fn restart(&mut self, step: u64) -> Result<(), IoError> {
        self.write(&Event {
            wall_time: now(),
            step: i64::try_from(step.saturating_add(1)).unwrap_or(i64::MAX),
            what: Some(What::SessionLog(SessionLog { status: 1 })),
        })
    }

    /// Where the events go.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes `scalars` (tag, value) at `step` as one event. Non-finite values are
    /// written as they are: TensorBoard shows them, and hiding them would hide a bug.
    pub fn scalars(&mut self, step: u64, scalars: &[(&str, f64)]) -> Result<(), IoError> {
        if scalars.is_empty() {
            return Ok(());
        }
        let value = scalars
            .iter()
            .map(|&(tag, v)| Value {
                tag: tag.to_string(),
                simple_value: Some(v as f32),
            })
            .collect();
        self.write(&Event {
            wall_time: now(),
            step: i64::try_from(step).unwrap_or(i64::MAX),
            what: Some(What::Summary(Summary { value })),
        })
    }

    /// Writes the buffered events to the file.
    pub fn flush(&mut self) -> Result<(), IoError> {
        self.out.flush().map_err(IoError::at("writing", &self.path))
    }

    fn write(&mut self, event: &Event) -> Result<(), IoError> {
        self.buf.clear();
        prost::Message::encode(event, &mut self.buf).expect("a Vec grows to hold any message");
        let len = (self.buf.len() as u64).to_le_bytes();
        let record = [
            &len[..],
            &masked_crc(&len).to_le_bytes(),
            &self.buf,
            &masked_crc(&self.buf).to_le_bytes(),
        ];
        for part in record {
            self.out
                .write_all(part)
                .map_err(IoError::at("writing", &self.path))?;
        }
        Ok(())
    }
}

/// This host's name, as TensorFlow puts it in event file names ("localhost" if unknown).
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname writes at most that much.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    match std::str::from_utf8(&buf[..end]) {
        Ok(name) if rc == 0 && !name.is_empty() => name.replace(['/', ' '], "_"),
        _ => "localhost".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads the records back, checking both CRCs of each.
    fn records(path: &Path) -> Vec<Event> {
        let bytes = std::fs::read(path).expect("event file");
        let mut at = 0;
        let mut out = Vec::new();
        while at < bytes.len() {
            let len_bytes = &bytes[at..at + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes")) as usize;
            let crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().expect("4 bytes"));
            assert_eq!(crc, masked_crc(len_bytes));
            let data = &bytes[at + 12..at + 12 + len];
            let crc = u32::from_le_bytes(
                bytes[at + 12 + len..at + 16 + len]
                    .try_into()
                    .expect("4 bytes"),
            );
            assert_eq!(crc, masked_crc(data));
            out.push(<Event as prost::Message>::decode(data).expect("an Event"));
            at += 16 + len;
        }
        out
    }

    #[test]
    fn events_are_framed_and_read_back() {
        let dir = std::env::temp_dir().join(format!("tb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let mut w = EventWriter::create(&dir).expect("create");
        w.scalars(
            10,
            &[
                ("charts/episodic_return", 12.0),
                ("charts/epsilon", 0.5),
                ("ipc/policy_lag_p50", 0.0),
            ],
        )
        .expect("write");
        w.scalars(20, &[]).expect("nothing to write");
        w.flush().expect("flush");
        let events = records(w.path());
        assert_eq!(events.len(), 2);
        assert_eq!(
            events[0].what,
            Some(What::FileVersion("brain.Event:2".into()))
        );
        let Some(What::Summary(s)) = &events[1].what else {
            panic!("{:?}", events[1]);
        };
        assert_eq!(events[1].step, 10);
        assert_eq!(s.value[0].tag, "charts/episodic_return");
        assert_eq!(
            (s.value[0].simple_value, s.value[1].simple_value),
            (Some(12.0), Some(0.5))
        );
        // A value of 0 is written too (left out, TensorBoard drops the point).
        assert_eq!(s.value[2].simple_value, Some(0.0));
        // A second writer in the same directory gets its own file.
        let again = EventWriter::create(&dir).expect("a second file");
        assert_ne!(again.path(), w.path());
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn the_masked_crc_is_tensorflows() {
        // crc32c("") = 0, masked: rotate (0) + 0xa282ead8.
        assert_eq!(masked_crc(b""), 0xa282_ead8);
        // crc32c("123456789") = 0xe3069283 (the CRC-32C check value).
        assert_eq!(
            masked_crc(b"123456789"),
            0xe306_9283u32.rotate_right(15).wrapping_add(0xa282_ead8)
        );
    }
}
