//! The one list of `learner train` flags that override a config value: each entry is
//! the flag (named by its field), its help, the config field it sets, whether a resumed
//! run may change it, and how it is applied. The clap arguments, the override step, the
//! resume check and the field -> flag names of error messages are all made from it.

use crate::config::{Engine, Field, TrainConfig};
use crate::replay::{InitialPriority, ReplayKind};
use crate::trainer::Loss;
use dqn_rollout::Schedule;
use std::path::PathBuf;

/// Whether `--resume` accepts a flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnResume {
    /// The checkpoint fixes the value (a hyperparameter or the actor set-up).
    Fixed,
    /// A resumed run may change it (budgets, checkpoint cadence, process paths).
    Free,
}

/// `--flag-name` of a field name.
fn kebab(field: &str) -> String {
    format!("--{}", field.replace('_', "-"))
}

macro_rules! overrides {
    ($(
        $(#[$attr:meta])*
        $flag:ident: $ty:ty => $field:path, $resume:ident, |$c:ident, $v:ident| $apply:expr;
    )*) => {
        /// The flags of `learner train` that override one config value each; an unset flag
        /// keeps the preset's (or the checkpoint's) value.
        #[derive(Debug, Default, clap::Args)]
        #[command(next_help_heading = "Overrides (unset: the preset's value for the env, or with --resume the checkpoint's; --print-config shows them)")]
        pub struct Overrides {
            $( $(#[$attr])* $flag: Option<$ty>, )*
        }

        impl Overrides {
            /// Sets every given flag's value in `cfg`.
            pub fn apply(self, cfg: &mut TrainConfig) {
                $(
                    if let Some($v) = self.$flag {
                        let $c = &mut *cfg;
                        $apply;
                    }
                )*
            }

            /// The given flags a resumed run may not change.
            pub fn fixed_given(&self) -> Vec<String> {
                let mut given = Vec::new();
                $(
                    if self.$flag.is_some() && OnResume::$resume == OnResume::Fixed {
                        given.push(kebab(stringify!($flag)));
                    }
                )*
                given
            }
        }

        /// The command-line flag that sets `field`.
        pub fn flag_of(field: Field) -> String {
            match field {
                $( $field => kebab(stringify!($flag)), )*
            }
        }
    };
}

overrides! {
    /// Engine: ipc (actor processes over shared memory) or sync (one thread, deterministic).
    #[arg(long, value_enum)]
    engine: Engine => Field::Engine, Fixed, |c, v| c.hyper.engine = v;
    /// Replay: none (newest transitions only), uniform or per (prioritized).
    #[arg(long, value_enum)]
    replay: ReplayKind => Field::Replay, Fixed, |c, v| c.hyper.replay = v;
    /// Epsilon schedule, e.g. exp:0.9999, linear:10000,end=0.02. Its step t counts the env
    /// steps of one actor slot (all its incarnations; the sync engine has one slot): with N
    /// actors, linear:T ends after about N*T env steps of the whole run.
    #[arg(long)]
    schedule: Schedule => Field::Schedule, Fixed, |c, v| c.hyper.schedule = v;
    /// Root seed of every random stream (default 0).
    #[arg(long)]
    seed: u64 => Field::Seed, Fixed, |c, v| c.hyper.seed = v;
    /// Hidden layer widths, e.g. 64,64.
    #[arg(long, value_delimiter = ',')]
    hidden: Vec<usize> => Field::Hidden, Fixed, |c, v| c.hyper.hidden = v;
    /// Adam learning rate.
    #[arg(long)]
    learning_rate: f32 => Field::LearningRate, Fixed, |c, v| c.hyper.learning_rate = v;
    /// Factor in (0, 1] on the learning rate from the first solving evaluation on.
    #[arg(long)]
    solved_lr_scale: f32 => Field::SolvedLrScale, Fixed, |c, v| c.hyper.solved_lr_scale = v;
    /// Discount factor.
    #[arg(long)]
    gamma: f32 => Field::Gamma, Fixed, |c, v| c.hyper.gamma = v;
    /// Env steps summed into each stored transition (n-step returns), 1 to 10; 1 is
    /// one-step DQN. Sums stop at episode ends; the bootstrap is discounted by gamma^k.
    #[arg(long)]
    n_step: u64 => Field::NStep, Fixed, |c, v| c.hyper.n_step = v;
    /// Transitions per gradient step.
    #[arg(long)]
    batch_size: usize => Field::BatchSize, Fixed, |c, v| c.hyper.batch_size = v;
    /// Replay capacity.
    #[arg(long)]
    buffer_size: usize => Field::BufferSize, Fixed, |c, v| c.hyper.buffer_size = v;
    /// Share of replay (0 to 0.5) kept for terminated transitions when it wraps; 0 is a
    /// plain ring. Ignored by --replay none.
    #[arg(long)]
    terminal_reserve: f64 => Field::TerminalReserve, Fixed, |c, v| c.hyper.terminal_reserve = v;
    /// Env steps before training starts.
    #[arg(long)]
    learning_starts: u64 => Field::LearningStarts, Fixed, |c, v| c.hyper.learning_starts = v;
    /// Env steps between training rounds.
    #[arg(long)]
    train_frequency: u64 => Field::TrainFrequency, Fixed, |c, v| c.hyper.train_frequency = v;
    /// Gradient steps per training round.
    #[arg(long)]
    gradient_steps: u64 => Field::GradientSteps, Fixed, |c, v| c.hyper.gradient_steps = v;
    /// Env steps between target-network syncs.
    #[arg(long)]
    target_update: u64 => Field::TargetUpdate, Fixed, |c, v| c.hyper.target_update = v;
    /// Polyak factor per target sync (1 = hard copy).
    #[arg(long)]
    tau: f32 => Field::Tau, Fixed, |c, v| c.hyper.tau = v;
    /// Loss: huber or mse.
    #[arg(long, value_enum)]
    loss: Loss => Field::Loss, Fixed, |c, v| c.hyper.loss = v;
    /// Double DQN targets (true/false).
    #[arg(long)]
    double_dqn: bool => Field::DoubleDqn, Fixed, |c, v| c.hyper.double_dqn = v;
    /// A dueling head: the last layer gives V and the advantages A, Q = V + A - mean(A)
    /// (true/false; the flag alone is true).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    dueling: bool => Field::Dueling, Fixed, |c, v| c.hyper.dueling = v;
    /// Global gradient-norm clip; 0 turns clipping off.
    #[arg(long)]
    max_grad_norm: f32 => Field::MaxGradNorm, Fixed, |c, v| c.hyper.max_grad_norm = (v != 0.0).then_some(v);
    /// Env-step budget.
    #[arg(long)]
    max_env_steps: u64 => Field::MaxEnvSteps, Free, |c, v| c.budget.max_env_steps = v;
    /// Training-episode budget (the run also stops at --max-env-steps).
    #[arg(long)]
    max_episodes: u64 => Field::MaxEpisodes, Free, |c, v| c.budget.max_episodes = Some(v);
    /// Wall-clock budget in seconds.
    #[arg(long)]
    max_seconds: f64 => Field::MaxSeconds, Free, |c, v| c.budget.max_seconds = Some(v);
    /// Stop at the first evaluation whose mean return reaches the env's threshold
    /// (CartPole-v1 475, Acrobot-v1 -100, MountainCar-v0 -110).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    until_solved: bool => Field::UntilSolved, Free, |c, v| c.budget.until_solved = v;
    /// Env steps between greedy evaluations.
    #[arg(long)]
    eval_every: u64 => Field::EvalEvery, Fixed, |c, v| c.hyper.eval_every = v;
    /// Episodes per periodic evaluation.
    #[arg(long)]
    eval_episodes: usize => Field::EvalEpisodes, Fixed, |c, v| c.hyper.eval_episodes = v;
    /// Episodes of the final evaluation.
    #[arg(long)]
    final_eval_episodes: usize => Field::FinalEvalEpisodes, Fixed, |c, v| c.hyper.final_eval_episodes = v;
    /// Write a checkpoint every N env steps and at the end (else only when a signal stops
    /// the run).
    #[arg(long)]
    checkpoint_every: u64 => Field::CheckpointEvery, Free, |c, v| c.budget.checkpoint_every = Some(v);
    /// Threads of each training step (default 1); the same seed learns the same bits on
    /// any number. Worth it for wide networks (256x256 and up) on an idle core.
    #[arg(long)]
    learner_threads: usize => Field::LearnerThreads, Free, |c, v| c.budget.learner_threads = v;
    /// Include the replay buffer in checkpoints (true/false; needed for an exact resume).
    #[arg(long)]
    checkpoint_replay: bool => Field::CheckpointReplay, Fixed, |c, v| c.hyper.checkpoint_replay = v;
    /// PER priority exponent alpha.
    #[arg(long)]
    per_alpha: f64 => Field::PerAlpha, Fixed, |c, v| c.hyper.per.alpha = v;
    /// PER: where a new transition's priority starts. max: the largest seen; actor: its
    /// |TD error| under the acting network, computed by the actors (Ape-X) or the sync
    /// engine's stepper, capped at the largest seen. Ignored without --replay per.
    #[arg(long, value_enum)]
    initial_priority: InitialPriority => Field::InitialPriority, Fixed, |c, v| c.hyper.per.initial_priority = v;
    /// PER importance-sampling exponent at the start (annealed to 1).
    #[arg(long)]
    per_beta0: f64 => Field::PerBeta0, Fixed, |c, v| c.hyper.per.beta0 = v;
    /// ipc: actor processes to spawn.
    #[arg(long)]
    actors: usize => Field::Actors, Fixed, |c, v| c.ipc.actors = v;
    /// ipc: schedule of one actor; give it once per actor, in index order.
    #[arg(long)]
    actor_schedule: Vec<Schedule> => Field::ActorSchedule, Fixed, |c, v| c.ipc.actor_schedules = v;
    /// ipc: give actor i of N the Ape-X epsilon 0.4^(1 + 7 i/(N-1)).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    apex: bool => Field::Apex, Fixed, |c, v| c.ipc.apex = v;
    /// ipc: transitions per shared-memory batch.
    #[arg(long)]
    actor_batch: usize => Field::ActorBatch, Fixed, |c, v| c.ipc.actor_batch = v;
    /// ipc: environments each actor steps together, acting with one batched forward pass.
    #[arg(long)]
    envs_per_actor: usize => Field::EnvsPerActor, Fixed, |c, v| c.ipc.envs_per_actor = v;
    /// ipc: broadcast weights every K gradient steps.
    #[arg(long)]
    weights_every: u64 => Field::WeightsEvery, Fixed, |c, v| c.ipc.weights_every = v;
    /// ipc: gradient steps the learner may lag its sample-to-insert ratio before actors wait.
    #[arg(long)]
    rate_error_buffer: u64 => Field::RateErrorBuffer, Fixed, |c, v| c.ipc.rate_error_buffer = v;
    /// ipc: batches queued per actor before its sends wait.
    #[arg(long)]
    queue_depth: usize => Field::QueueDepth, Fixed, |c, v| c.ipc.queue_depth = v;
    /// ipc: batches each actor may have in flight while the learner is not training-bound.
    #[arg(long)]
    credit_window: u64 => Field::CreditWindow, Fixed, |c, v| c.ipc.credit_window = v;
    /// ipc: while training-bound, grant the next batch when this few owed updates remain.
    #[arg(long)]
    credit_lead: u64 => Field::CreditLead, Fixed, |c, v| c.ipc.credit_lead = v;
    /// ipc: times each actor is respawned after its process dies mid-run.
    #[arg(long)]
    actor_restarts: u32 => Field::ActorRestarts, Fixed, |c, v| c.ipc.actor_restarts = v;
    /// ipc: seconds an actor may hold credit without delivering a batch before it is
    /// declared stalled (its credit revoked, the process killed and respawned).
    #[arg(long)]
    actor_stall_timeout: f64 => Field::ActorStallTimeout, Free, |c, v| c.ipc.stall_timeout = v;
    /// ipc: start the run's clock (its time budget, seconds to solve) only once this many
    /// actors have claimed a slot, spawned, joined by hand or remote (default 0: at once).
    #[arg(long)]
    wait_for_actors: usize => Field::WaitForActors, Free, |c, v| c.ipc.wait_for_actors = v;
    /// ipc: seconds to wait for --wait-for-actors before the run fails (default 600).
    #[arg(long)]
    wait_timeout: f64 => Field::WaitTimeout, Free, |c, v| c.ipc.wait_timeout = v;
    /// ipc: run id used in every service name (default: derived from pid and time).
    #[arg(long)]
    run_id: String => Field::RunId, Free, |c, v| c.ipc.run_id = Some(v);
    /// ipc: path of the actor binary (default: `actor` next to this executable).
    #[arg(long)]
    actor_bin: PathBuf => Field::ActorBin, Free, |c, v| c.ipc.actor_bin = Some(v);
    /// ipc: also take actors from other hosts, over Zenoh: listen at quic/HOST:PORT (with
    /// --tls-ca, --tls-cert, --tls-key) or tcp/HOST:PORT (e.g. tcp/0.0.0.0:7447). Remote
    /// actors must hold the run secret (run-secret in the run directory); plain TCP is
    /// not encrypted: keep it on a trusted network.
    #[arg(long, value_name = "quic/HOST:PORT")]
    listen: String => Field::Listen, Free, |c, v| c.ipc.listen = Some(v);
    /// ipc: slots for remote actors (with --listen): indices --actors to --actors + N - 1,
    /// joined with `actor --connect`.
    #[arg(long)]
    remote_actors: usize => Field::RemoteActors, Fixed, |c, v| c.ipc.remote_actors = v;
    /// ipc: slots for actors joined by hand on this host (Python actors, `actor
    /// --index`), after the spawned and remote ones (default 2; 256 slots in all at most).
    #[arg(long, value_name = "N")]
    join_slots: usize => Field::JoinSlots, Fixed, |c, v| c.ipc.join_slots = v;
    /// ipc: seconds without a word on a Zenoh link after which its peer counts as gone.
    #[arg(long, value_name = "SECS")]
    lease: f64 => Field::Lease, Free, |c, v| c.ipc.lease = v;
    /// ipc, with --listen quic/..: PEM file of the CA that signed the remote actors'
    /// certificates (and the learner's); `learner tls-certs` makes one.
    #[arg(long, value_name = "PEM")]
    tls_ca: PathBuf => Field::TlsCa, Free, |c, v| c.ipc.tls_ca = Some(v);
    /// ipc, with --listen quic/..: PEM file of the learner's certificate, naming the host
    /// the actors connect to.
    #[arg(long, value_name = "PEM")]
    tls_cert: PathBuf => Field::TlsCert, Free, |c, v| c.ipc.tls_cert = Some(v);
    /// ipc, with --listen quic/..: PEM file of the learner's private key.
    #[arg(long, value_name = "PEM")]
    tls_key: PathBuf => Field::TlsKey, Free, |c, v| c.ipc.tls_key = Some(v);
    /// ipc, with --listen: the run secret remote actors must hold, from this file
    /// (`learner tls-certs` writes one) instead of run-secret in the run directory.
    #[arg(long, value_name = "FILE")]
    run_secret_file: PathBuf => Field::RunSecretFile, Free, |c, v| c.ipc.run_secret_file = Some(v);
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, clap::Parser)]
    struct Wrapper {
        #[command(flatten)]
        flags: Overrides,
    }

    fn parse(args: &[&str]) -> Overrides {
        Wrapper::try_parse_from(std::iter::once("train").chain(args.iter().copied()))
            .expect("parses")
            .flags
    }

    #[test]
    fn flags_override_their_field_and_nothing_else() {
        let mut c = crate::config::Preset::Default.config(dqn_env::EnvId::CartPole);
        let before = c.clone();
        parse(&[
            "--batch-size",
            "32",
            "--until-solved",
            "--max-grad-norm",
            "0",
        ])
        .apply(&mut c);
        assert_eq!(c.hyper.batch_size, 32);
        assert!(c.budget.until_solved);
        assert_eq!(c.hyper.max_grad_norm, None);
        c.hyper.batch_size = before.hyper.batch_size;
        c.budget.until_solved = false;
        c.hyper.max_grad_norm = before.hyper.max_grad_norm;
        assert_eq!(c, before);
    }

    #[test]
    fn resume_knows_which_flags_a_checkpoint_fixes() {
        let f = parse(&[
            "--seed",
            "0",
            "--max-env-steps",
            "9",
            "--actor-schedule",
            "exp",
        ]);
        assert_eq!(f.fixed_given(), vec!["--seed", "--actor-schedule"]);
        assert!(
            parse(&["--max-seconds", "3", "--run-id", "x"])
                .fixed_given()
                .is_empty()
        );
    }

    #[test]
    fn every_field_names_the_flag_that_sets_it() {
        assert_eq!(flag_of(Field::BatchSize), "--batch-size");
        assert_eq!(flag_of(Field::ActorSchedule), "--actor-schedule");
        assert_eq!(flag_of(Field::PerAlpha), "--per-alpha");
        assert_eq!(flag_of(Field::Actors), "--actors");
    }
}
