//! Every hyperparameter of a DQN run, as one resolved value written to `config.json`,
//! and the presets it starts from.

use crate::replay::{PerParams, ReplayKind};
use crate::trainer::Loss;
use dqn_common::Schedule;

/// Where env stepping happens.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// One thread steps the env and trains in turn: deterministic for a seed.
    Sync,
    /// Actor processes step envs and stream transitions over iceoryx2 to this learner.
    Ipc,
}

/// Settings of the multi-process engine.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IpcConfig {
    /// Actor processes to spawn.
    pub actors: usize,
    /// Per-actor schedules (actor i gets entry i); empty: every actor uses `schedule`,
    /// unless `apex` is set.
    #[serde(
        serialize_with = "crate::rundir::display_all",
        deserialize_with = "crate::rundir::parse_all"
    )]
    pub actor_schedules: Vec<Schedule>,
    /// Give actor i of N the Ape-X constant epsilon `0.4^(1 + 7 i/(N-1))`.
    pub apex: bool,
    /// Transitions per shared-memory batch.
    pub actor_batch: usize,
    /// Broadcast weights every this many gradient steps.
    pub weights_every: u64,
    /// Gradient steps the learner may fall behind the target sample-to-insert ratio
    /// before it stops ingesting (and actors wait), like Reverb's error buffer.
    pub rate_error_buffer: u64,
    /// Train at all (false: an ingest-only learner, for measuring the transport).
    pub train: bool,
    /// Run id in every service name (None: derived from the process id and time).
    pub run_id: Option<String>,
    /// Path of the actor binary (None: `actor` next to the learner's executable).
    pub actor_bin: Option<std::path::PathBuf>,
    /// Batches each actor's queue at the learner holds before senders wait (a safety
    /// margin above `credit_window`, which normally keeps queues from filling).
    pub queue_depth: usize,
    /// Batches each actor may have in flight while the learner is not training-bound.
    pub credit_window: u64,
    /// While training-bound, grant the next batch once this few owed updates remain.
    pub credit_lead: u64,
    /// Times each actor slot is respawned after its process dies mid-run.
    pub actor_restarts: u32,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            actors: 2,
            actor_schedules: Vec::new(),
            apex: false,
            actor_batch: 64,
            weights_every: 10,
            rate_error_buffer: 250,
            train: true,
            run_id: None,
            actor_bin: None,
            queue_depth: 8,
            credit_window: 2,
            credit_lead: 2,
            actor_restarts: 3,
        }
    }
}

impl IpcConfig {
    /// The schedule actor `i` explores with.
    pub fn schedule_of(&self, i: usize, default: Schedule) -> Schedule {
        if let Some(s) = self.actor_schedules.get(i) {
            *s
        } else if self.apex {
            Schedule::apex(
                i,
                self.actors,
                dqn_common::schedule::APEX_EPSILON,
                dqn_common::schedule::APEX_ALPHA,
            )
        } else {
            default
        }
    }
}

/// A named starting point for the hyperparameters; flags override single fields.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Tuned here to solve CartPole-v1 fast and reliably.
    Default,
    /// The study: two hidden layers of 8, MSE loss, `exp:0.9999`.
    Paper,
    /// rl-baselines3-zoo's CartPole-v1 DQN settings.
    Zoo,
}

/// A fully resolved DQN run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// The preset the values started from.
    pub preset: Preset,
    /// Engine.
    pub engine: Engine,
    /// Replay kind.
    pub replay: ReplayKind,
    /// Exploration schedule over global env steps.
    #[serde(
        serialize_with = "crate::rundir::display",
        deserialize_with = "crate::rundir::parse"
    )]
    pub schedule: Schedule,
    /// Root seed of every random stream.
    pub seed: u64,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Adam step size.
    pub learning_rate: f32,
    /// Discount factor.
    pub gamma: f32,
    /// Transitions per gradient step.
    pub batch_size: usize,
    /// Replay capacity in transitions.
    pub buffer_size: usize,
    /// Env steps before the first gradient step.
    pub learning_starts: u64,
    /// Env steps between training rounds.
    pub train_frequency: u64,
    /// Gradient steps per training round.
    pub gradient_steps: u64,
    /// Env steps between target-network syncs (CleanRL's `target_network_frequency`).
    pub target_update: u64,
    /// Polyak factor at each sync: 1 is a hard copy.
    pub tau: f32,
    /// Regression loss.
    pub loss: Loss,
    /// Double DQN targets.
    pub double_dqn: bool,
    /// Global gradient-norm clip (None: off).
    pub max_grad_norm: Option<f32>,
    /// Env-step budget.
    pub max_env_steps: u64,
    /// Training-episode budget (None: none); the run stops after this many episodes.
    pub max_episodes: Option<u64>,
    /// Wall-clock budget in seconds (None: none).
    pub max_seconds: Option<f64>,
    /// Stop at the first evaluation whose mean return is >= [`SOLVED_RETURN`].
    pub until_solved: bool,
    /// Env steps between greedy evaluations.
    pub eval_every: u64,
    /// Episodes per periodic evaluation.
    pub eval_episodes: usize,
    /// Episodes of the final evaluation.
    pub final_eval_episodes: usize,
    /// Write a checkpoint every this many env steps and at the end (None: only when a
    /// signal stops the run).
    pub checkpoint_every: Option<u64>,
    /// Include the replay buffer in checkpoints (needed for an exact resume).
    pub checkpoint_replay: bool,
    /// Prioritized replay's parameters (used with `replay = per`).
    pub per: PerParams,
    /// The multi-process engine's settings (used with `engine = ipc`).
    pub ipc: IpcConfig,
}

/// CartPole-v1's `reward_threshold`: a mean return at or above it counts as solved.
pub const SOLVED_RETURN: f64 = 475.0;

impl Preset {
    /// The preset's values.
    pub fn config(self) -> TrainConfig {
        let default = TrainConfig {
            preset: self,
            engine: Engine::Ipc,
            replay: ReplayKind::Uniform,
            schedule: "linear:4000,end=0.02"
                .parse()
                .expect("preset schedule is valid"),
            seed: 0,
            hidden: vec![64, 64],
            learning_rate: 3e-3,
            gamma: 0.99,
            batch_size: 64,
            buffer_size: 50_000,
            learning_starts: 1_000,
            train_frequency: 4,
            gradient_steps: 1,
            target_update: 200,
            tau: 1.0,
            loss: Loss::Huber,
            double_dqn: true,
            max_grad_norm: Some(10.0),
            max_env_steps: 50_000,
            max_episodes: None,
            max_seconds: None,
            until_solved: false,
            eval_every: 1_000,
            eval_episodes: 20,
            final_eval_episodes: 100,
            checkpoint_every: None,
            checkpoint_replay: true,
            per: PerParams::default(),
            ipc: IpcConfig::default(),
        };
        match self {
            Self::Default => default,
            Self::Paper => TrainConfig {
                hidden: vec![8, 8],
                learning_rate: 1e-3,
                train_frequency: 1,
                loss: Loss::Mse,
                schedule: "exp:0.9999".parse().expect("preset schedule is valid"),
                double_dqn: false,
                max_grad_norm: None,
                buffer_size: 10_000,
                batch_size: 32,
                learning_starts: 32,
                target_update: 100,
                ..default
            },
            Self::Zoo => TrainConfig {
                hidden: vec![256, 256],
                learning_rate: 2.3e-3,
                batch_size: 64,
                buffer_size: 100_000,
                learning_starts: 1_000,
                gamma: 0.99,
                target_update: 10,
                train_frequency: 256,
                gradient_steps: 128,
                // 1 -> 0.04 over the first 16% of 50000 steps.
                schedule: "linear:8000,end=0.04"
                    .parse()
                    .expect("preset schedule is valid"),
                max_env_steps: 50_000,
                double_dqn: false,
                ..default
            },
        }
    }
}

impl TrainConfig {
    /// Checks every value, naming the flag at fault.
    pub fn validate(&self) -> Result<(), crate::Error> {
        let bad = |msg: String| Err(crate::Error::Config(msg));
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(format!(
                "--hidden {:?}: give one or more widths >= 1",
                self.hidden
            ));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad(format!(
                "--learning-rate {} must be > 0",
                self.learning_rate
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad(format!("--gamma {} must be in [0, 1]", self.gamma));
        }
        for (flag, v) in [
            ("--batch-size", self.batch_size as u64),
            ("--buffer-size", self.buffer_size as u64),
            ("--train-frequency", self.train_frequency),
            ("--gradient-steps", self.gradient_steps),
            ("--target-update", self.target_update),
            ("--max-env-steps", self.max_env_steps),
            ("--eval-every", self.eval_every),
            ("--eval-episodes", self.eval_episodes as u64),
            ("--final-eval-episodes", self.final_eval_episodes as u64),
        ] {
            if v == 0 {
                return bad(format!("{flag} must be >= 1"));
            }
        }
        if self.batch_size > self.buffer_size {
            return bad(format!(
                "--batch-size {} is larger than --buffer-size {}",
                self.batch_size, self.buffer_size
            ));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad(format!("--tau {} must be in (0, 1]", self.tau));
        }
        if let Some(m) = self.max_grad_norm
            && !(m.is_finite() && m > 0.0)
        {
            return bad(format!("--max-grad-norm {m} must be > 0"));
        }
        if self.checkpoint_every == Some(0) {
            return bad("--checkpoint-every must be >= 1".into());
        }
        if self.max_episodes == Some(0) {
            return bad("--max-episodes must be >= 1".into());
        }
        if let Some(s) = self.max_seconds
            && !(s.is_finite() && s > 0.0)
        {
            return bad(format!("--max-seconds {s} must be > 0"));
        }
        let ipc = &self.ipc;
        for (flag, v) in [
            ("--actors", ipc.actors as u64),
            ("--actor-batch", ipc.actor_batch as u64),
            ("--weights-every", ipc.weights_every),
            ("--queue-depth", ipc.queue_depth as u64),
            ("--credit-window", ipc.credit_window),
        ] {
            if v == 0 {
                return bad(format!("{flag} must be >= 1"));
            }
        }
        let max = dqn_common::messages::MAX_ACTORS;
        if ipc.actors + 2 > max {
            return bad(format!("--actors {} is more than {}", ipc.actors, max - 2));
        }
        if ipc.queue_depth as u64 <= ipc.credit_window {
            return bad(format!(
                "--queue-depth {} must exceed --credit-window {}",
                ipc.queue_depth, ipc.credit_window
            ));
        }
        if ipc.actor_batch > 4096 {
            return bad(format!(
                "--actor-batch {} is more than 4096",
                ipc.actor_batch
            ));
        }
        if !ipc.actor_schedules.is_empty() && ipc.actor_schedules.len() != ipc.actors {
            return bad(format!(
                "--actor-schedule given {} times for --actors {}: give one per actor",
                ipc.actor_schedules.len(),
                ipc.actors
            ));
        }
        if let Some(run) = &ipc.run_id {
            dqn_common::messages::validate_run_id(run).map_err(crate::Error::Config)?;
        }
        self.per
            .validate()
            .map_err(|e| crate::Error::Config(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_zoo_matches_the_zoo() {
        for p in [Preset::Default, Preset::Paper, Preset::Zoo] {
            p.config().validate().expect("preset validates");
        }
        let zoo = Preset::Zoo.config();
        assert_eq!(zoo.hidden, vec![256, 256]);
        assert_eq!((zoo.train_frequency, zoo.gradient_steps), (256, 128));
        assert!((zoo.schedule.epsilon(8000) - 0.04).abs() < 1e-12);
        assert!((zoo.schedule.epsilon(0) - 1.0).abs() < 1e-12);
        let paper = Preset::Paper.config();
        assert_eq!((paper.hidden.clone(), paper.loss), (vec![8, 8], Loss::Mse));
    }

    #[test]
    fn bad_values_name_their_flag() {
        let mut c = Preset::Default.config();
        c.batch_size = c.buffer_size + 1;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("--batch-size")
        );
        let mut c = Preset::Default.config();
        c.gradient_steps = 0;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("--gradient-steps")
        );
        let mut c = Preset::Default.config();
        c.per.alpha = 2.0;
        assert!(c.validate().is_err());
    }
}
