//! `actor`: join a running learner's run and stream transitions to it until told to stop.

use actor::{ActorConfig, ActorError, ConfigError};
use clap::Parser;
use dqn_env::EnvId;
use dqn_rollout::launch::ActorArgs;
use dqn_rollout::{Schedule, Scorer};
use dqn_wire::LinkError;
#[cfg(feature = "remote")]
use dqn_wire::remote::{RunSecret, TlsFiles};
#[cfg(feature = "remote")]
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// One actor process of a learner run.
#[derive(Debug, Parser)]
#[command(name = "actor", version, about, allow_negative_numbers = true)]
struct Args {
    /// Run id of the learner to join (printed by `learner train`).
    #[arg(long)]
    run: String,
    /// This actor's index, unique within the run.
    #[arg(long)]
    index: u32,
    /// Only warnings and errors on stderr.
    #[arg(short, long, conflicts_with = "verbose")]
    quiet: bool,
    /// More on stderr: -v debug, -vv trace (RUST_LOG, when set, decides instead).
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Incarnation the learner reserved for an actor it spawned (by hand: leave it out,
    /// and the learner assigns one).
    #[arg(long)]
    generation: Option<u32>,
    /// Environment to step: cartpole, acrobot, mountaincar or synthetic:D (D observation
    /// values, 1 to 4096); must match the learner's.
    #[arg(long, value_name = "ENV", default_value_t = EnvId::CartPole)]
    env: EnvId,
    /// Epsilon schedule over this actor's env steps.
    #[arg(long, default_value = "linear:4000,end=0.02")]
    schedule: Schedule,
    /// Root seed of the run (the actor's streams derive from it and the index).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Transitions per batch.
    #[arg(long, default_value_t = 64)]
    batch_size: usize,
    /// Hidden widths of the network; must match the learner's.
    #[arg(long, value_delimiter = ',', default_value = "128,128")]
    hidden: Vec<usize>,
    /// The network has a dueling head (Q = V + A - mean(A)); must match the learner's.
    #[arg(long)]
    dueling: bool,
    /// Score every step's priority, its |TD error| under this actor's network with this
    /// discount (the learner's --gamma), for a run with --initial-priority actor; without
    /// it the steps go unscored and start at the largest priority.
    #[arg(long, value_name = "GAMMA")]
    priority_gamma: Option<f32>,
    /// Environments stepped together, each with its own seed streams and episodes; their
    /// greedy actions come from one batched forward pass.
    #[arg(long, default_value_t = 1)]
    envs_per_actor: usize,
    /// Seconds to wait for the learner to appear.
    #[arg(long, default_value_t = 10.0)]
    connect_timeout: f64,
    /// Seconds a send may wait on a full learner queue before the actor checks that the
    /// learner still runs (it waits on while it does).
    #[arg(long, default_value_t = 5.0)]
    send_timeout: f64,
    /// How to reach a learner on another host.
    #[cfg(feature = "remote")]
    #[command(flatten)]
    remote: RemoteArgs,
}

/// The flags of an actor on another host than its learner's (Zenoh).
#[cfg(feature = "remote")]
#[derive(Debug, clap::Args)]
struct RemoteArgs {
    /// Join a learner on another host over Zenoh: its `--listen` endpoint, reached at
    /// quic/HOST:PORT or tcp/HOST:PORT (without it: the learner on this host, over shared
    /// memory).
    #[arg(long, value_name = "quic/HOST:PORT")]
    connect: Option<String>,
    /// The learner's run secret (the run-secret file of its run directory, copied here
    /// with mode 0600); needed with --connect.
    #[arg(long, value_name = "FILE", requires = "connect")]
    run_secret_file: Option<PathBuf>,
    /// With --connect quic/..: PEM file of the CA that signed the learner's certificate
    /// (and this actor's).
    #[arg(long, value_name = "PEM", requires = "connect")]
    tls_ca: Option<PathBuf>,
    /// With --connect quic/..: PEM file of this actor's certificate.
    #[arg(long, value_name = "PEM", requires = "connect")]
    tls_cert: Option<PathBuf>,
    /// With --connect quic/..: PEM file of this actor's private key.
    #[arg(long, value_name = "PEM", requires = "connect")]
    tls_key: Option<PathBuf>,
    /// Seconds without a word on the Zenoh link after which the learner counts as gone
    /// (with --connect).
    #[arg(long, value_name = "SECS", default_value_t = 1.0, requires = "connect")]
    lease: f64,
}

impl Args {
    /// The validated config, or a usage message naming the flag.
    fn resolve(self) -> Result<ActorConfig, String> {
        let seconds = |flag: &str, v: f64| {
            if !(0.0..=actor::MAX_WAIT_SECS).contains(&v) {
                return Err(format!(
                    "{flag} {v} must be a number of seconds in [0, {}]",
                    actor::MAX_WAIT_SECS
                ));
            }
            Ok(Duration::from_secs_f64(v))
        };
        let cfg = ActorConfig {
            connect_timeout: seconds("--connect-timeout", self.connect_timeout)?,
            send_timeout: seconds("--send-timeout", self.send_timeout)?,
            #[cfg(feature = "remote")]
            remote: self.remote.resolve(seconds)?,
            args: ActorArgs {
                run: self.run,
                index: self.index,
                generation: self.generation.unwrap_or(dqn_wire::ASSIGN_GENERATION),
                env: self.env,
                schedule: self.schedule,
                seed: self.seed,
                batch_size: self.batch_size,
                hidden: self.hidden,
                envs: self.envs_per_actor,
                dueling: self.dueling,
                scorer: self.priority_gamma.map(|gamma| Scorer { gamma }),
            },
        };
        cfg.validate().map_err(|e| match e {
            ConfigError::RunId(e) => format!("--run: {e}"),
            ConfigError::Index(_) => format!("--index: {e}"),
            ConfigError::BatchSize(_) => format!("--batch-size: {e}"),
            ConfigError::Envs(_) => format!("--envs-per-actor: {e}"),
            ConfigError::BatchOfRounds { .. } => format!("--batch-size, --envs-per-actor: {e}"),
            ConfigError::Shape(e) => format!("--hidden: {e}"),
            ConfigError::Gamma(_) => format!("--priority-gamma: {e}"),
            ConfigError::External | ConfigError::Width(_) => format!("--env: {e}"),
            ConfigError::Endpoint(_) => format!("--connect: {e}"),
            ConfigError::Lease(_) => format!("--lease: {e}"),
            ConfigError::Tls(_) => e.to_string(),
        })?;
        Ok(cfg)
    }
}

#[cfg(feature = "remote")]
impl RemoteArgs {
    /// The remote link's config, or None for a learner on this host.
    fn resolve(
        self,
        seconds: impl Fn(&str, f64) -> Result<Duration, String>,
    ) -> Result<Option<dqn_wire::RemoteConfig>, String> {
        Ok(match self.connect {
            Some(endpoint) => {
                let path = self.run_secret_file.ok_or_else(|| {
                    "--connect needs --run-secret-file: the run-secret file of the learner's run directory".to_string()
                })?;
                let secret =
                    RunSecret::read(&path).map_err(|e| format!("--run-secret-file: {e}"))?;
                let tls = match (self.tls_ca, self.tls_cert, self.tls_key) {
                    (Some(ca), Some(cert), Some(key)) => Some(TlsFiles { ca, cert, key }),
                    (None, None, None) => None,
                    _ => {
                        return Err(
                            "TLS needs all three of --tls-ca, --tls-cert and --tls-key".into()
                        );
                    }
                };
                Some(dqn_wire::RemoteConfig {
                    endpoint,
                    lease: seconds("--lease", self.lease)?,
                    tls,
                    secret,
                })
            }
            None => None,
        })
    }
}

fn main() -> ExitCode {
    // First, so that a signal at any later moment (the learner's death sends SIGTERM to
    // the actors it spawned) makes the actor stop cleanly.
    dqn_os::signal::install();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let args = Args::parse();
    let verbosity = if args.quiet {
        -1
    } else {
        i8::try_from(args.verbose).unwrap_or(i8::MAX)
    };
    let bad_log = dqn_os::log::init(&format!("actor {}", args.index), verbosity);
    for bad in bad_log {
        tracing::warn!("RUST_LOG: '{bad}' is neither a level nor TARGET=LEVEL; ignored");
    }
    let cfg = match args.resolve() {
        Ok(cfg) => cfg,
        Err(msg) => {
            dqn_os::errln!("error: {msg}");
            return ExitCode::from(2);
        }
    };
    let (index, envs) = (cfg.args.index, cfg.args.envs);
    let announce = |c: &dqn_wire::Claimed| {
        tracing::info!(
            "claimed slot {index} as generation {}, stepping {envs} env(s); its schedule continues at env step {}",
            c.generation,
            c.steps
        );
    };
    match actor::run(&cfg, announce) {
        Ok(r) => {
            tracing::info!(
                "{} batches sent ({} undelivered), {} env steps ({} transitions refused as non-finite), {} weight updates, last policy version {}",
                r.batches_sent,
                r.batches_undelivered,
                r.env_steps,
                r.rejected,
                r.weight_updates,
                r.policy_version
            );
            if r.interrupted {
                ExitCode::from(130)
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::from(match e {
                ActorError::Config(_) => 2,
                ActorError::Link(LinkError::Interrupted) => 130,
                _ => 1,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learners_command_line_parses_back_to_the_same_arguments() {
        let plain = ActorArgs {
            run: "r1".into(),
            index: 3,
            generation: 7,
            env: EnvId::Acrobot,
            schedule: "linear:8000,end=0.04".parse().expect("schedule"),
            seed: 11,
            batch_size: 32,
            hidden: vec![16, 8],
            envs: 4,
            dueling: false,
            scorer: None,
        };
        let scored = ActorArgs {
            dueling: true,
            scorer: Some(Scorer { gamma: 0.987 }),
            ..plain.clone()
        };
        for spawned in [plain, scored] {
            let argv = std::iter::once("actor".to_string()).chain(spawned.to_args());
            let cfg = Args::try_parse_from(argv)
                .expect("the actor parses what the learner writes")
                .resolve()
                .expect("valid");
            assert_eq!(cfg.args, spawned);
        }
    }
}
