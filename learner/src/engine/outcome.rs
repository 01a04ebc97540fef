//! How a run ended: its stop reason and the metrics written to `metrics.json` (the one
//! definition of that file's schema; the study reads runs back through it).

use super::ipc::ledger::PipelineMetrics;
use crate::metrics::Percentiles;

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The env-step or episode budget was used up.
    Budget,
    /// An evaluation solved the task and `until_solved` was set.
    Solved,
    /// The wall-clock budget was used up.
    TimeLimit,
    /// A stop signal (Ctrl-C, SIGTERM, SIGHUP, SIGQUIT) arrived.
    Interrupted,
    /// Training produced a non-finite loss, gradient or parameter.
    Diverged,
}

impl StopReason {
    /// What stopped the run, in words.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Budget => "its env-step or episode budget was spent",
            Self::Solved => "it solved the env (--until-solved)",
            Self::TimeLimit => "its time budget was spent (--max-seconds)",
            Self::Interrupted => "a stop signal",
            Self::Diverged => "training diverged (a non-finite loss, gradient or parameter)",
        }
    }
}

/// Where a run's returns come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Evaluation {
    /// Greedy episodes the learner plays itself (every built-in env).
    #[default]
    Greedy,
    /// The actors' own training episodes, reported in-band: an external env, which the
    /// learner cannot step; no periodic evaluation, and nothing counts as solved.
    ActorEpisodes,
}

/// Where a run diverged.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Divergence {
    /// Gradient steps completed before the step that diverged.
    pub updates: u64,
    /// Env steps stored by then.
    pub env_steps: u64,
    /// That step's loss.
    pub loss: f32,
    /// That step's gradient norm.
    pub grad_norm: f32,
}

/// The end-of-run metrics of either engine.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunMetrics {
    /// Why the run ended.
    pub stop_reason: StopReason,
    /// Some evaluation reached the env's reward threshold (475 on CartPole-v1).
    pub solved: bool,
    /// Env steps taken.
    pub env_steps: u64,
    /// Gradient steps taken.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Wall-clock seconds of the run (evaluations included).
    pub wall_seconds: f64,
    /// Wall-clock seconds spent in periodic greedy evaluations.
    pub eval_seconds: f64,
    /// Env steps at the first solving evaluation.
    pub env_steps_to_solve: Option<u64>,
    /// Training episodes finished at the first solving evaluation.
    pub episodes_to_solve: Option<u64>,
    /// Wall seconds at the first solving evaluation.
    pub seconds_to_solve: Option<f64>,
    /// Where the final return comes from.
    #[serde(default)]
    pub evaluation: Evaluation,
    /// Mean return of the final greedy evaluation (with [`Evaluation::ActorEpisodes`]:
    /// of the actors' latest training episodes, up to 100); None when there were no
    /// episodes to average (a diverged run, or an external env no actor fed).
    pub final_eval_mean_return: Option<f64>,
    /// Episodes in the final evaluation (fewer than configured when a signal cut it
    /// short; 0 when the run diverged).
    pub final_eval_episodes: usize,
    /// Mean return of the best periodic evaluation (its network is `best.safetensors`).
    #[serde(default)]
    pub best_eval_mean_return: Option<f64>,
    /// Env steps at the best periodic evaluation.
    #[serde(default)]
    pub best_eval_env_step: Option<u64>,
    /// Of the periodic evaluations after the first solving one, the fraction that
    /// reached the threshold: whether the policy stayed solved (None: none came after).
    #[serde(default)]
    pub evals_at_threshold_after_first_solve: Option<f64>,
    /// Where training diverged (stop reason `diverged`).
    #[serde(default)]
    pub divergence: Option<Divergence>,
    /// Gradient steps per wall second.
    pub updates_per_second: f64,
    /// Env steps per wall second.
    pub env_steps_per_second: f64,
    /// Latency of one gradient step, in microseconds.
    pub train_step: Percentiles,
    /// Latency of drawing one batch, in microseconds.
    pub replay_sample: Percentiles,
    /// Latency of one batch's priority update, in microseconds (PER only).
    pub replay_update: Percentiles,
}

/// What a run produced: `metrics.json` is this, with both parts flattened into one object.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Outcome {
    /// The run's metrics.
    #[serde(flatten)]
    pub metrics: RunMetrics,
    /// The transport's accounting and latencies (ipc engine only).
    #[serde(flatten)]
    pub pipeline: Option<PipelineMetrics>,
}

impl Outcome {
    /// True when a signal cut the run short.
    pub fn interrupted(&self) -> bool {
        self.metrics.stop_reason == StopReason::Interrupted
    }
}
