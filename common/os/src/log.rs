//! Diagnostics with levels, through the ecosystem's facade (`tracing`): one small
//! subscriber writes each event as one stderr line, `<program>: message` (`warning: ` or
//! `error: ` before the message at those levels), through [`console`](crate::console) so
//! that a closed stderr never panics, and above the progress bar while one is drawn
//! ([`route`]). This program's own events (targets `learner`, `actor`, `dqn_*`) show
//! from `info` on; `-q` keeps warnings and errors, `-v` adds `debug`, `-vv` `trace`;
//! other crates' (Zenoh's) show only when `RUST_LOG` asks, which, when set, decides
//! everything (`RUST_LOG=debug`, `RUST_LOG=learner=trace,zenoh=info`). Parts of the
//! program that listen to other crates' events (the Zenoh warnings the remote transport
//! reports) [`tap`] them, as one process has one subscriber.

use crate::console::{Stream, line};
use std::fmt::Write as _;
use std::sync::{OnceLock, PoisonError, RwLock};
use tracing_core::field::{Field, Visit};
use tracing_core::span::{Attributes, Id, Record};
use tracing_core::subscriber::Interest;
use tracing_core::{Dispatch, Event, Level, LevelFilter, Metadata, Subscriber};

/// Where formatted lines go instead of stderr (a progress bar's `println`).
pub type Sink = Box<dyn Fn(String) + Send + Sync>;

/// Which events a tap wants, and what it does with one.
struct Tap {
    wanted: fn(&Metadata<'_>) -> bool,
    on: Box<dyn Fn(&Event<'_>) + Send + Sync>,
}

/// Which events become lines.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Filter {
    /// The level of this program's own targets.
    ours: LevelFilter,
    /// The level of every other target.
    others: LevelFilter,
    /// `target=level` directives: the longest matching prefix wins.
    directives: Vec<(String, LevelFilter)>,
}

/// The targets of this program's own crates.
const OURS: [&str; 3] = ["learner", "actor", "dqn_"];

impl Filter {
    /// This program's events from `info` on, shifted by `verbosity` (-1: warnings and
    /// errors only; 1: debug; 2 or more: trace); nobody else's.
    pub fn verbosity(verbosity: i8) -> Self {
        let ours = match verbosity {
            i8::MIN..=-1 => LevelFilter::WARN,
            0 => LevelFilter::INFO,
            1 => LevelFilter::DEBUG,
            2.. => LevelFilter::TRACE,
        };
        Self {
            ours,
            others: LevelFilter::OFF,
            directives: Vec::new(),
        }
    }

    /// `RUST_LOG`'s form: comma-separated `level` (every target) or `target=level`
    /// directives over `base`; returns the filter and the directives it could not read.
    pub fn parse(spec: &str, base: Self) -> (Self, Vec<String>) {
        let mut f = base;
        let mut bad = Vec::new();
        for d in spec.split(',').map(str::trim).filter(|d| !d.is_empty()) {
            match d.split_once('=') {
                None => match d.parse::<LevelFilter>() {
                    Ok(level) => (f.ours, f.others) = (level, level),
                    Err(_) => f.directives.push((d.to_string(), LevelFilter::TRACE)),
                },
                Some((target, level)) => match level.parse::<LevelFilter>() {
                    Ok(level) if !target.is_empty() => {
                        f.directives.push((target.to_string(), level));
                    }
                    _ => bad.push(d.to_string()),
                },
            }
        }
        (f, bad)
    }

    /// The level a target's events show from.
    fn level_of(&self, target: &str) -> LevelFilter {
        let directive = self
            .directives
            .iter()
            .filter(|(t, _)| target.starts_with(t.as_str()))
            .max_by_key(|(t, _)| t.len());
        match directive {
            Some((_, level)) => *level,
            None if OURS.iter().any(|o| target.starts_with(o)) => self.ours,
            None => self.others,
        }
    }

    /// True when an event of `m` becomes a line.
    pub fn enabled(&self, m: &Metadata<'_>) -> bool {
        m.is_event() && *m.level() <= self.level_of(m.target())
    }

    /// The most verbose level any target shows.
    fn max(&self) -> LevelFilter {
        self.directives
            .iter()
            .map(|(_, l)| *l)
            .fold(self.ours.max(self.others), LevelFilter::max)
    }
}

/// The one subscriber of this process.
struct Logger {
    program: RwLock<String>,
    filter: RwLock<Filter>,
    sink: RwLock<Option<Sink>>,
    taps: RwLock<Vec<Tap>>,
}

static LOGGER: OnceLock<Option<&'static Logger>> = OnceLock::new();

/// The installed logger; `None` when another subscriber was installed first.
fn logger() -> Option<&'static Logger> {
    *LOGGER.get_or_init(|| {
        let program = std::env::args()
            .next()
            .and_then(|p| {
                std::path::Path::new(&p)
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
            })
            .unwrap_or_else(|| "dqn".into());
        let logger: &'static Logger = Box::leak(Box::new(Logger {
            program: RwLock::new(program),
            filter: RwLock::new(Filter::verbosity(0)),
            sink: RwLock::new(None),
            taps: RwLock::new(Vec::new()),
        }));
        tracing_core::dispatcher::set_global_default(Dispatch::new(Handle(logger)))
            .ok()
            .map(|()| logger)
    })
}

/// Names the lines `program` and sets which events show: `RUST_LOG` when it is set, else
/// `verbosity` (see [`Filter::verbosity`]). Returns the `RUST_LOG` directives that could
/// not be read (they are ignored).
pub fn init(program: &str, verbosity: i8) -> Vec<String> {
    let Some(l) = logger() else {
        return Vec::new();
    };
    let base = Filter::verbosity(verbosity);
    let (filter, bad) = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => Filter::parse(&spec, base),
        _ => (base, Vec::new()),
    };
    *l.program.write().unwrap_or_else(PoisonError::into_inner) = program.to_string();
    *l.filter.write().unwrap_or_else(PoisonError::into_inner) = filter;
    tracing_core::callsite::rebuild_interest_cache();
    bad
}

/// Sends the lines to `sink` instead of stderr (None: back to stderr).
pub fn route(sink: Option<Sink>) {
    if let Some(l) = logger() {
        *l.sink.write().unwrap_or_else(PoisonError::into_inner) = sink;
    }
}

/// Hands every event `wanted` accepts to `on`, whatever the filter shows; false when
/// another subscriber was installed first (then nothing is handed).
pub fn tap(wanted: fn(&Metadata<'_>) -> bool, on: Box<dyn Fn(&Event<'_>) + Send + Sync>) -> bool {
    let Some(l) = logger() else {
        return false;
    };
    l.taps
        .write()
        .unwrap_or_else(PoisonError::into_inner)
        .push(Tap { wanted, on });
    tracing_core::callsite::rebuild_interest_cache();
    true
}

/// An event's message and other fields, as one line.
#[derive(Default)]
struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }
}

/// The line of an event of `level` with `text` for `program`.
fn format_line(program: &str, level: Level, text: &str) -> String {
    let tag = match level {
        Level::ERROR => "error: ",
        Level::WARN => "warning: ",
        Level::INFO => "",
        Level::DEBUG => "debug: ",
        Level::TRACE => "trace: ",
    };
    format!("{program}: {tag}{text}")
}

/// The logger as tracing's subscriber.
struct Handle(&'static Logger);

impl Handle {
    fn shows(&self, m: &Metadata<'_>) -> bool {
        self.0
            .filter
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .enabled(m)
    }

    fn tapped(&self, m: &Metadata<'_>) -> bool {
        self.0
            .taps
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .iter()
            .any(|t| (t.wanted)(m))
    }
}

impl Subscriber for Handle {
    fn register_callsite(&self, m: &'static Metadata<'static>) -> Interest {
        if self.shows(m) || self.tapped(m) {
            Interest::always()
        } else {
            Interest::never()
        }
    }

    fn enabled(&self, m: &Metadata<'_>) -> bool {
        self.shows(m) || self.tapped(m)
    }

    fn max_level_hint(&self) -> Option<LevelFilter> {
        let shown = self
            .0
            .filter
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .max();
        let tapped = self.0.taps.read().map_or(LevelFilter::TRACE, |t| {
            if t.is_empty() {
                LevelFilter::OFF
            } else {
                LevelFilter::TRACE
            }
        });
        Some(shown.max(tapped))
    }

    fn new_span(&self, _: &Attributes<'_>) -> Id {
        Id::from_u64(1)
    }

    fn record(&self, _: &Id, _: &Record<'_>) {}

    fn record_follows_from(&self, _: &Id, _: &Id) {}

    fn event(&self, event: &Event<'_>) {
        let m = event.metadata();
        for t in self
            .0
            .taps
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .iter()
        {
            if (t.wanted)(m) {
                (t.on)(event);
            }
        }
        if !self.shows(m) {
            return;
        }
        let mut text = Text::default();
        event.record(&mut text);
        let program = self
            .0
            .program
            .read()
            .unwrap_or_else(PoisonError::into_inner);
        let text = format_line(&program, *m.level(), &text.0);
        match &*self.0.sink.read().unwrap_or_else(PoisonError::into_inner) {
            Some(sink) => sink(text),
            None => line(Stream::Stderr, format_args!("{text}")),
        }
    }

    fn enter(&self, _: &Id) {}

    fn exit(&self, _: &Id) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_shift_with_verbosity_and_others_stay_quiet() {
        let at = |f: &Filter, t: &str| f.level_of(t);
        assert_eq!(
            at(&Filter::verbosity(0), "learner::engine"),
            LevelFilter::INFO
        );
        assert_eq!(at(&Filter::verbosity(-1), "actor"), LevelFilter::WARN);
        assert_eq!(
            at(&Filter::verbosity(1), "dqn_wire::remote"),
            LevelFilter::DEBUG
        );
        assert_eq!(at(&Filter::verbosity(3), "learner"), LevelFilter::TRACE);
        assert_eq!(at(&Filter::verbosity(3), "zenoh::net"), LevelFilter::OFF);
    }

    #[test]
    fn rust_log_sets_levels_by_target_and_names_what_it_cannot_read() {
        let (f, bad) = Filter::parse(
            "warn, zenoh=info, zenoh::net=debug, learner::engine::ipc=trace, x=loud",
            Filter::verbosity(0),
        );
        assert_eq!(bad, vec!["x=loud"]);
        assert_eq!(f.level_of("learner::cli"), LevelFilter::WARN);
        assert_eq!(
            f.level_of("learner::engine::ipc::inbox"),
            LevelFilter::TRACE
        );
        assert_eq!(f.level_of("zenoh::session"), LevelFilter::INFO);
        assert_eq!(f.level_of("zenoh::net::runtime"), LevelFilter::DEBUG);
        assert_eq!(f.level_of("quinn"), LevelFilter::WARN);
        assert_eq!(f.max(), LevelFilter::TRACE);
    }

    #[test]
    fn a_line_names_the_program_and_the_level_when_it_is_not_info() {
        assert_eq!(
            format_line("learner", Level::INFO, "run id r1"),
            "learner: run id r1"
        );
        assert_eq!(
            format_line("actor 3", Level::ERROR, "lost"),
            "actor 3: error: lost"
        );
        assert_eq!(
            format_line("learner", Level::WARN, "plain TCP"),
            "learner: warning: plain TCP"
        );
    }
}
