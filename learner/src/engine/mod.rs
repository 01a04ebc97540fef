//! Engines: the loops that connect environment stepping to the learner. They share the
//! learner core, the evaluator and the recorder.

pub mod core;
pub mod eval;
pub mod ipc;
pub mod record;
pub mod sync;

use crate::config::TrainConfig;
use core::LearnerCore;
use record::{Recorder, RunMetrics, StopReason};

/// Index offset of the final evaluation's episodes in the `Eval` stream, apart from the
/// periodic evaluations'.
const FINAL_EVAL_INDEX: u64 = 1 << 32;

/// The end-of-run metrics of either engine, after the final greedy evaluation.
pub(crate) fn final_metrics(
    cfg: &TrainConfig,
    core: &LearnerCore,
    rec: &Recorder,
    stop_reason: StopReason,
    env_steps: u64,
) -> RunMetrics {
    let wall_seconds = rec.elapsed();
    let final_eval = eval::evaluate(
        core.online(),
        cfg.final_eval_episodes,
        cfg.seed,
        FINAL_EVAL_INDEX,
    );
    let solved = rec.solved_at();
    RunMetrics {
        stop_reason,
        solved: solved.is_some(),
        env_steps,
        updates: core.updates(),
        episodes: rec.episodes(),
        wall_seconds,
        eval_seconds: rec.eval_seconds(),
        env_steps_to_solve: solved.map(|s| s.env_steps),
        episodes_to_solve: solved.map(|s| s.episodes),
        seconds_to_solve: solved.map(|s| s.seconds),
        final_eval_mean_return: final_eval.mean,
        final_eval_episodes: cfg.final_eval_episodes,
        updates_per_second: core.updates() as f64 / wall_seconds.max(1e-9),
        env_steps_per_second: env_steps as f64 / wall_seconds.max(1e-9),
        train_step: core.train_step.percentiles(),
        replay_sample: core.replay_sample.percentiles(),
        replay_update: core.replay_update.percentiles(),
    }
}
