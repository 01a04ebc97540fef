//! What the `learner` command line reports, and its exit codes: 2 for the user's input,
//! 1 for faults while running, 130 after a termination signal.

use super::flags::flag_of;
use crate::engine::RunError;
use crate::engine::ipc::launcher::ActorsError;
use crate::rundir::RunDirError;
use crate::study::StudyError;
use crate::tabular::TabularError;
use dqn_wire::WireError;

/// A failed command.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A flag value the command refuses, already phrased with its flag name.
    #[error("{0}")]
    Usage(String),
    /// A run failed.
    #[error("{}", describe_run(.0))]
    Run(#[from] RunError),
    /// A sweep, figure or comparison failed.
    #[error("{}", describe_study(.0))]
    Study(#[from] StudyError),
    /// A tabular run failed.
    #[error(transparent)]
    Tabular(#[from] TabularError),
    /// A file could not be written.
    #[error(transparent)]
    Io(#[from] crate::rundir::IoError),
    /// The run directory cannot be used.
    #[error("{}", describe_dir(.0))]
    RunDir(#[from] RunDirError),
    /// The machine refused a step of the command (a port, a file, a process).
    #[error("{what}: {source}")]
    System {
        /// What was being done.
        what: &'static str,
        /// Why it failed.
        source: std::io::Error,
    },
    /// A certificate set could not be made.
    #[error("learner tls-certs: {0}")]
    Certs(#[from] crate::certs::CertError),
    /// The kernel benchmark could not run.
    #[error("learner bench kernels: {0}")]
    Kernels(#[from] crate::bench::kernels::KernelBenchError),
    /// Training diverged; the run directory keeps its last finite checkpoint.
    #[error(
        "training diverged at update {} after {} env steps (loss {}, gradient norm {}); metrics.json says stop_reason \"diverged\", and the run keeps its last periodic checkpoint, if it wrote one; a smaller --learning-rate or a --max-grad-norm may help",
        .0.updates, .0.env_steps, .0.loss, .0.grad_norm
    )]
    Diverged(crate::engine::outcome::Divergence),
}

impl Error {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        let usage = match self {
            Self::Usage(_) => true,
            Self::Run(e) => e.is_usage(),
            Self::Study(StudyError::Interrupted) => return 130,
            Self::Study(e) => e.is_usage(),
            Self::Kernels(crate::bench::kernels::KernelBenchError::Interrupted) => return 130,
            Self::Kernels(_) => false,
            Self::Tabular(e) => e.is_usage(),
            Self::Certs(e) => e.is_usage(),
            // The directory given cannot be used: choose another.
            Self::RunDir(_) => true,
            Self::Io(_) | Self::Diverged(_) | Self::System { .. } => false,
        };
        if usage { 2 } else { 1 }
    }
}

/// A run error in the user's terms: config fields as flags, with advice where it helps.
pub(super) fn describe_run(e: &RunError) -> String {
    match e {
        RunError::Config(c) => format!("invalid configuration: {}", c.describe(&flag_of)),
        RunError::Wire(w @ WireError::Session { .. }) => match listen_hint(&w.to_string()) {
            Some(hint) => format!("{w}; {hint}"),
            None => w.to_string(),
        },
        RunError::Wire(w) if w.is_usage() => {
            format!("{w}; is another learner using this run id? (choose another with --run-id)")
        }
        RunError::Actors(ActorsError::BinaryNotFound(_)) => {
            format!("{e} (build it with `cargo build --release -p actor`, or pass --actor-bin)")
        }
        RunError::Checkpoint(c) if c.is_usage() => format!(
            "{c}; --resume takes a run directory written with --checkpoint-every (or stopped by a signal)"
        ),
        other => other.to_string(),
    }
}

/// Advice for a learner's Zenoh session that could not listen, by what Zenoh said; none
/// where the cause is not one of these.
fn listen_hint(message: &str) -> Option<&'static str> {
    let m = message.to_ascii_lowercase();
    let any = |needles: &[&str]| needles.iter().any(|n| m.contains(n));
    if any(&["address already in use", "addrinuse", "os error 98"]) {
        Some("is another learner listening there? (choose another port with --listen)")
    } else if any(&["cannot assign requested address", "os error 99"]) {
        Some("that address is not one of this host's (listen on one of its addresses, or 0.0.0.0)")
    } else if any(&[
        "failed to lookup",
        "name or service not known",
        "resolve",
        "no such host",
        "temporary failure in name resolution",
    ]) {
        Some("the host name did not resolve (give an address, or a name this host resolves)")
    } else if any(&["certificate", "private key", "tls", "pem", "rustls"]) {
        Some(
            "check --tls-ca, --tls-cert and --tls-key: the key must be the certificate's, and both signed by the CA (`learner tls-certs` makes a matching set)",
        )
    } else {
        None
    }
}

/// A run-directory error in the user's terms.
fn describe_dir(e: &RunDirError) -> String {
    match e {
        RunDirError::HoldsRun(_) => format!(
            "{e}; continue it with --resume, replace it with --overwrite, or choose another --out"
        ),
        RunDirError::Missing(_) => format!("{e} to resume (no config.json)"),
        other => other.to_string(),
    }
}

/// A study error in the user's terms.
fn describe_study(e: &StudyError) -> String {
    match e {
        StudyError::Invalid { field, problem } => format!("{} {problem}", study_flag(field)),
        StudyError::Mismatch { .. } => {
            format!("{e}; use another --out, or the same flags to resume")
        }
        StudyError::Run(r) => describe_run(r),
        StudyError::RunDir(d) => describe_dir(d),
        other => other.to_string(),
    }
}

/// The flag of a sweep or comparison spec field.
fn study_flag(field: &str) -> String {
    match field {
        "schedules" => "--schedule".into(),
        other => format!("--{}", other.replace('_', "-")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_listening_failure_gets_the_hint_of_its_cause_or_none() {
        let hint = |m: &str| listen_hint(m).unwrap_or("none");
        assert!(hint("listening on tcp/127.0.0.1:7447: Can not create a new TCP listener bound to 127.0.0.1:7447: Address already in use (os error 98)").contains("another learner"));
        assert!(hint("listening on tcp/nosuch.invalid:7447: failed to lookup address information: Name or service not known").contains("did not resolve"));
        assert!(
            hint("listening on quic/127.0.0.1:7447: invalid private key for certificate")
                .contains("--tls-key")
        );
        assert!(
            hint("listening on tcp/10.9.9.9:7447: Cannot assign requested address (os error 99)")
                .contains("not one of this host's")
        );
        assert_eq!(
            hint("listening on tcp/127.0.0.1:7447: something else"),
            "none"
        );
        for m in [
            "Address already in use",
            "private key",
            "os error 99",
            "failed to lookup",
        ] {
            let h = hint(m);
            assert_eq!(h.matches('(').count(), h.matches(')').count(), "{h}");
        }
    }

    #[test]
    fn study_fields_are_shown_as_their_flags() {
        let e = Error::from(StudyError::Invalid {
            field: "max_env_steps",
            problem: "must be >= 1".into(),
        });
        assert_eq!(e.to_string(), "--max-env-steps must be >= 1");
        assert_eq!(e.exit_code(), 2);
        let e = Error::from(StudyError::Invalid {
            field: "schedules",
            problem: "x".into(),
        });
        assert_eq!(e.to_string(), "--schedule x");
        assert_eq!(Error::from(StudyError::Interrupted).exit_code(), 130);
    }
}
