//! The synchronous engine: one thread acts, stores and trains in turn, in CleanRL's
//! order. Bit-for-bit deterministic for a seed (with no `max_seconds` budget).

use crate::config::TrainConfig;
use crate::engine::core::LearnerCore;
use crate::engine::record::{Recorder, RunMetrics, StopReason};
use crate::progress::Progress;
use crate::rundir::RunDir;
use dqn_common::seed::{self, Stream};
use dqn_common::{Activations, CartPole, Transition};

/// Trains per `cfg`, writing into `dir`; returns the end-of-run metrics.
pub fn run(
    cfg: &TrainConfig,
    dir: &RunDir,
    progress: Progress,
) -> Result<RunMetrics, crate::Error> {
    let mut core = LearnerCore::new(cfg)?;
    let mut rec = Recorder::new(dir, cfg.max_env_steps, progress)?;
    let mut env = CartPole::new();
    let mut reset_rng = seed::rng(cfg.seed, Stream::EnvReset, 0);
    let mut explore_rng = seed::rng(cfg.seed, Stream::Explore, 0);
    let mut acts = Activations::new(core.online().shape(), 1);

    let mut obs = env.reset(&mut reset_rng);
    let mut ep_return = 0.0;
    let mut env_steps = 0;
    let mut stop_reason = StopReason::Budget;
    while env_steps < cfg.max_env_steps {
        let epsilon = cfg.schedule.epsilon(env_steps);
        let action = core
            .online()
            .epsilon_greedy(&obs, epsilon, &mut explore_rng, &mut acts);
        let out = env.step(action)?;
        core.insert(&Transition {
            obs,
            next_obs: out.obs,
            action,
            reward: out.reward,
            terminated: u32::from(out.terminated),
            truncated: u32::from(out.truncated),
        });
        env_steps += 1;
        ep_return += f64::from(out.reward);
        obs = out.obs;
        if out.terminated || out.truncated {
            rec.episode(env_steps, ep_return, env.episode_steps(), epsilon)?;
            ep_return = 0.0;
            obs = env.reset(&mut reset_rng);
        }

        if env_steps > cfg.learning_starts {
            if env_steps.is_multiple_of(cfg.train_frequency) {
                let progress = env_steps as f64 / cfg.max_env_steps as f64;
                core.train(cfg.gradient_steps, progress)
                    .map_err(|e| crate::Error::Config(format!("replay: {e}")))?;
            }
            if env_steps.is_multiple_of(cfg.target_update) {
                core.sync_target();
            }
        }
        if env_steps.is_multiple_of(cfg.eval_every) {
            let first = rec.evaluate(core.online(), cfg, env_steps, core.updates())?;
            if first && cfg.until_solved {
                stop_reason = StopReason::Solved;
                break;
            }
        }
        if env_steps.is_multiple_of(256) {
            rec.tick(env_steps, epsilon, core.updates());
            if cfg.max_seconds.is_some_and(|s| rec.elapsed() >= s) {
                stop_reason = StopReason::TimeLimit;
                break;
            }
        }
        if cfg.max_episodes.is_some_and(|m| rec.episodes() >= m) {
            break;
        }
    }
    rec.finish()?;
    Ok(super::final_metrics(
        cfg,
        &core,
        &rec,
        stop_reason,
        env_steps,
    ))
}
