//! Lines for the terminal that never panic: `println!` and `eprintln!` panic when their
//! stream is closed or full (`learner train | head`, `> /dev/full`, a closed ssh session),
//! which would kill a run before its checkpoint and `metrics.json`. [`outln!`](crate::outln)
//! and [`errln!`](crate::errln) write a whole line or nothing, and a stream that failed
//! once is left alone from then on: the program goes on, and [`lost_output`] tells `main`
//! what was lost so that it can say so in one line.

use std::io::{self, Write};
use std::sync::atomic::{AtomicU64, Ordering};

/// Lines that could not be written to stdout, stderr.
static LOST: [AtomicU64; 2] = [AtomicU64::new(0), AtomicU64::new(0)];
/// The raw OS error of each stream's first failure, plus one (0: none).
static FIRST_ERROR: [AtomicU64; 2] = [AtomicU64::new(0), AtomicU64::new(0)];

/// Which standard stream a line goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Standard output: results.
    Stdout,
    /// Standard error: diagnostics.
    Stderr,
}

impl Stream {
    fn index(self) -> usize {
        match self {
            Self::Stdout => 0,
            Self::Stderr => 1,
        }
    }
}

/// Writes `args` and a newline to `stream` as one write, unless that stream failed before.
/// A failure is counted, never raised.
pub fn line(stream: Stream, args: std::fmt::Arguments<'_>) {
    let i = stream.index();
    if FIRST_ERROR[i].load(Ordering::Relaxed) != 0 {
        LOST[i].fetch_add(1, Ordering::Relaxed);
        return;
    }
    let mut text = args.to_string();
    text.push('\n');
    let written = match stream {
        Stream::Stdout => {
            let mut out = io::stdout().lock();
            out.write_all(text.as_bytes()).and_then(|()| out.flush())
        }
        Stream::Stderr => io::stderr().lock().write_all(text.as_bytes()),
    };
    if let Err(e) = written {
        let code = e.raw_os_error().unwrap_or(libc::EIO);
        let _ = FIRST_ERROR[i].compare_exchange(
            0,
            u64::from(code.unsigned_abs()) + 1,
            Ordering::Relaxed,
            Ordering::Relaxed,
        );
        LOST[i].fetch_add(1, Ordering::Relaxed);
    }
}

/// What a stream lost: the lines and the error that closed it.
#[derive(Debug)]
pub struct Lost {
    /// Lines not written.
    pub lines: u64,
    /// The first error.
    pub error: io::Error,
}

impl Lost {
    /// The reader went away (`| head`): nothing to report, the user chose it.
    pub fn reader_left(&self) -> bool {
        self.error.kind() == io::ErrorKind::BrokenPipe
    }
}

/// What `stream` lost since the start, if anything.
pub fn lost_output(stream: Stream) -> Option<Lost> {
    let i = stream.index();
    let code = FIRST_ERROR[i].load(Ordering::Relaxed);
    (code != 0).then(|| Lost {
        lines: LOST[i].load(Ordering::Relaxed),
        error: io::Error::from_raw_os_error(i32::try_from(code - 1).unwrap_or(libc::EIO)),
    })
}

/// Says once, on stderr, that stdout lost lines for another reason than a reader that
/// left: the last thing `main` does.
pub fn report_lost_stdout(program: &str) {
    if let Some(lost) = lost_output(Stream::Stdout).filter(|l| !l.reader_left()) {
        line(
            Stream::Stderr,
            format_args!(
                "{program}: {} line(s) of output lost: stdout failed: {}",
                lost.lines, lost.error
            ),
        );
    }
}

/// `println!` that never panics: see [`console`](crate::console).
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::console::line($crate::console::Stream::Stdout, format_args!($($arg)*))
    };
}

/// `eprintln!` that never panics: see [`console`](crate::console).
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::console::line($crate::console::Stream::Stderr, format_args!($($arg)*))
    };
}
