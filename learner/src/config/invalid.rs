//! Why a configuration was refused, as data: the field at fault and the rule it broke.
//! The library names fields as the config does; the command line maps each field to its
//! flag, so no flag name lives in library code.

/// A configuration value that can be refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[allow(missing_docs)]
pub enum Field {
    Engine,
    Replay,
    Schedule,
    Seed,
    Hidden,
    LearningRate,
    SolvedLrScale,
    Gamma,
    NStep,
    BatchSize,
    BufferSize,
    TerminalReserve,
    LearningStarts,
    TrainFrequency,
    GradientSteps,
    TargetUpdate,
    Tau,
    Loss,
    DoubleDqn,
    Dueling,
    MaxGradNorm,
    MaxEnvSteps,
    MaxEpisodes,
    MaxSeconds,
    UntilSolved,
    EvalEvery,
    EvalEpisodes,
    FinalEvalEpisodes,
    CheckpointEvery,
    LearnerThreads,
    CheckpointReplay,
    PerAlpha,
    PerBeta0,
    InitialPriority,
    Actors,
    ActorSchedule,
    Apex,
    ActorBatch,
    EnvsPerActor,
    WeightsEvery,
    RateErrorBuffer,
    QueueDepth,
    CreditWindow,
    CreditLead,
    ActorRestarts,
    ActorStallTimeout,
    WaitForActors,
    WaitTimeout,
    RunId,
    ActorBin,
    Listen,
    RemoteActors,
    JoinSlots,
    Lease,
    TlsCa,
    TlsCert,
    TlsKey,
    RunSecretFile,
}

impl Field {
    /// The field's name in `config.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Engine => "engine",
            Self::Replay => "replay",
            Self::Schedule => "schedule",
            Self::Seed => "seed",
            Self::Hidden => "hidden",
            Self::LearningRate => "learning_rate",
            Self::SolvedLrScale => "solved_lr_scale",
            Self::Gamma => "gamma",
            Self::NStep => "n_step",
            Self::BatchSize => "batch_size",
            Self::BufferSize => "buffer_size",
            Self::TerminalReserve => "terminal_reserve",
            Self::LearningStarts => "learning_starts",
            Self::TrainFrequency => "train_frequency",
            Self::GradientSteps => "gradient_steps",
            Self::TargetUpdate => "target_update",
            Self::Tau => "tau",
            Self::Loss => "loss",
            Self::DoubleDqn => "double_dqn",
            Self::Dueling => "dueling",
            Self::MaxGradNorm => "max_grad_norm",
            Self::MaxEnvSteps => "max_env_steps",
            Self::MaxEpisodes => "max_episodes",
            Self::MaxSeconds => "max_seconds",
            Self::UntilSolved => "until_solved",
            Self::EvalEvery => "eval_every",
            Self::EvalEpisodes => "eval_episodes",
            Self::FinalEvalEpisodes => "final_eval_episodes",
            Self::CheckpointEvery => "checkpoint_every",
            Self::LearnerThreads => "learner_threads",
            Self::CheckpointReplay => "checkpoint_replay",
            Self::PerAlpha => "per.alpha",
            Self::PerBeta0 => "per.beta0",
            Self::InitialPriority => "per.initial_priority",
            Self::Actors => "ipc.actors",
            Self::ActorSchedule => "ipc.actor_schedules",
            Self::Apex => "ipc.apex",
            Self::ActorBatch => "ipc.actor_batch",
            Self::EnvsPerActor => "ipc.envs_per_actor",
            Self::WeightsEvery => "ipc.weights_every",
            Self::RateErrorBuffer => "ipc.rate_error_buffer",
            Self::QueueDepth => "ipc.queue_depth",
            Self::CreditWindow => "ipc.credit_window",
            Self::CreditLead => "ipc.credit_lead",
            Self::ActorRestarts => "ipc.actor_restarts",
            Self::ActorStallTimeout => "ipc.stall_timeout",
            Self::WaitForActors => "ipc.wait_for_actors",
            Self::WaitTimeout => "ipc.wait_timeout",
            Self::RunId => "ipc.run_id",
            Self::ActorBin => "ipc.actor_bin",
            Self::Listen => "ipc.listen",
            Self::RemoteActors => "ipc.remote_actors",
            Self::JoinSlots => "ipc.join_slots",
            Self::Lease => "ipc.lease",
            Self::TlsCa => "ipc.tls_ca",
            Self::TlsCert => "ipc.tls_cert",
            Self::TlsKey => "ipc.tls_key",
            Self::RunSecretFile => "ipc.run_secret_file",
        }
    }
}

/// The rule a value broke.
#[derive(Debug, Clone, PartialEq)]
pub enum Rule {
    /// It must be at least this.
    AtLeast(u64),
    /// It must be at most this.
    AtMost(u64),
    /// It must lie in this range, in words (e.g. "in (0, 1]").
    Within(&'static str),
    /// It must not exceed another field's value.
    NotAbove(Field, String),
    /// It must exceed another field's value.
    Above(Field, String),
    /// It must be a multiple of another field's value.
    MultipleOf(Field, String),
    /// A list must have one entry per unit of another field.
    OnePer(Field, String),
    /// The run would need more memory than there is.
    Memory {
        /// What it would need and what there is, in words.
        detail: String,
    },
    /// Anything else, in words.
    Other(String),
}

/// A value as a user can read it: a number whose decimal form runs past 20 characters
/// (`1e300` is written with 301 digits) in scientific notation, anything else as given.
fn readable(text: String) -> String {
    match text.parse::<f64>() {
        Ok(v) if text.len() > 20 && v.is_finite() => format!("{v:e}"),
        _ => text,
    }
}

/// A refused configuration value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}", self.describe(&|f: Field| f.name().to_string()))]
pub struct ConfigError {
    /// The field at fault.
    pub field: Field,
    /// Its value, as text.
    pub value: String,
    /// What it must be.
    pub rule: Rule,
}

impl ConfigError {
    /// A refusal of `field` with `value` under `rule`.
    pub fn new(field: Field, value: impl std::fmt::Display, rule: Rule) -> Self {
        Self {
            field,
            value: readable(value.to_string()),
            rule,
        }
    }

    /// The message, with fields named by `name` (config names, or command-line flags).
    pub fn describe(&self, name: &dyn Fn(Field) -> String) -> String {
        let (me, v) = (name(self.field), &self.value);
        match &self.rule {
            Rule::AtLeast(n) => format!("{me} {v} must be >= {n}"),
            Rule::AtMost(n) => format!("{me} {v} must be <= {n}"),
            Rule::Within(range) => format!("{me} {v} must be {range}"),
            Rule::NotAbove(other, ov) => format!("{me} {v} is larger than {} {ov}", name(*other)),
            Rule::Above(other, ov) => format!("{me} {v} must exceed {} {ov}", name(*other)),
            Rule::MultipleOf(other, ov) => {
                format!("{me} {v} must be a multiple of {} {ov}", name(*other))
            }
            Rule::OnePer(other, ov) => {
                format!(
                    "{me} given {v} times for {} {ov}: give one per actor",
                    name(*other)
                )
            }
            Rule::Memory { detail } => format!("{me} {v}: the run {detail}"),
            Rule::Other(text) => format!("{me} {v}: {text}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_and_tiny_numbers_are_shown_in_scientific_notation() {
        let e = ConfigError::new(Field::MaxSeconds, 1e300, Rule::Within("in (0, 1e7]"));
        assert_eq!(e.value, "1e300");
        assert_eq!(
            ConfigError::new(Field::MaxSeconds, 1e-300, Rule::Within("x")).value,
            "1e-300"
        );
        assert_eq!(
            ConfigError::new(Field::MaxEnvSteps, u64::MAX, Rule::AtMost(1)).value,
            u64::MAX.to_string()
        );
        assert_eq!(
            ConfigError::new(Field::MaxSeconds, 2.5, Rule::Within("x")).value,
            "2.5"
        );
    }
}
