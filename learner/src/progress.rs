//! Progress bars on stderr (hidden automatically when stderr is not a terminal).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` units with a message slot for live figures.
pub fn bar(len: u64, unit: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let template = format!("{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{msg}}");
    if let Ok(style) = ProgressStyle::with_template(&template) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

/// Whether a run draws its own progress bar (a sweep draws one over all its runs instead).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Draw the run's bar on stderr.
    Shown,
    /// Draw nothing.
    Hidden,
}

impl Progress {
    /// A bar over `len` units, or a hidden one.
    pub fn bar(self, len: u64, unit: &str) -> ProgressBar {
        match self {
            Self::Shown => bar(len, unit),
            Self::Hidden => ProgressBar::hidden(),
        }
    }
}
