//! How a run shows its progress on stderr: a bar on a terminal, a plain line every few
//! seconds in a file or a pipe (a log, CI, `nohup`), or nothing.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::time::Duration;

/// A bar over `len` units with a message slot for live figures.
pub fn bar(len: u64, unit: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let shown = pb.clone();
    // Log lines go above the bar while it is drawn, straight to stderr once it is done.
    dqn_os::log::route(Some(Box::new(move |line| {
        if shown.is_finished() || shown.is_hidden() {
            dqn_os::errln!("{line}");
        } else {
            shown.println(line);
        }
    })));
    let template = format!("{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{msg}}");
    if let Ok(style) = ProgressStyle::with_template(&template) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

/// Seconds between two progress lines when stderr is not a terminal, unless told.
pub const LINE_EVERY_SECONDS: f64 = 5.0;

/// Whether and how a run shows its progress (a sweep draws one bar over all its runs
/// instead, so its runs show nothing).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// A bar on stderr, drawn only while stderr is a terminal.
    Shown,
    /// A plain line on stderr at most this often.
    Lines(Duration),
    /// Nothing.
    Hidden,
}

impl Progress {
    /// What a command run by a person shows: nothing when `quiet`, a bar on a terminal,
    /// else a line every `line_every`.
    pub fn on_stderr(quiet: bool, line_every: Duration) -> Self {
        if quiet {
            Self::Hidden
        } else if std::io::stderr().is_terminal() {
            Self::Shown
        } else {
            Self::Lines(line_every)
        }
    }

    /// A bar over `len` units, or a hidden one when progress is not drawn as a bar.
    pub fn bar(self, len: u64, unit: &str) -> ProgressBar {
        match self {
            Self::Shown => bar(len, unit),
            Self::Lines(_) | Self::Hidden => ProgressBar::hidden(),
        }
    }

    /// How often a plain progress line is printed, if it is.
    pub fn line_every(self) -> Option<Duration> {
        match self {
            Self::Lines(every) => Some(every),
            Self::Shown | Self::Hidden => None,
        }
    }
}
