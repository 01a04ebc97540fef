//! The synchronous engine: one thread acts, stores and trains in turn, in CleanRL's
//! order. Bit-for-bit deterministic for a seed (with no `max_seconds` budget), and a run
//! resumed from a checkpoint continues exactly as the uninterrupted run would have.

use crate::checkpoint::{self, Checkpoint, EngineState, SyncState};
use crate::config::TrainConfig;
use crate::engine::core::LearnerCore;
use crate::engine::record::{Recorder, RunMetrics, StopReason};
use crate::progress::Progress;
use crate::rundir::RunDir;
use dqn_common::seed::{self, Rng, Stream};
use dqn_common::{Activations, CartPole, Observation, Transition};

/// Everything the loop carries from one step to the next.
struct Loop {
    core: LearnerCore,
    rec: Recorder,
    env: CartPole,
    obs: Observation,
    reset_rng: Rng,
    explore_rng: Rng,
    ep_return: f64,
    env_steps: u64,
}

impl Loop {
    fn fresh(cfg: &TrainConfig, dir: &RunDir, progress: Progress) -> Result<Self, crate::Error> {
        let mut env = CartPole::new();
        let mut reset_rng = seed::rng(cfg.seed, Stream::EnvReset, 0);
        let obs = env.reset(&mut reset_rng);
        Ok(Self {
            core: LearnerCore::new(cfg)?,
            rec: Recorder::new(dir, cfg.max_env_steps, progress)?,
            env,
            obs,
            reset_rng,
            explore_rng: seed::rng(cfg.seed, Stream::Explore, 0),
            ep_return: 0.0,
            env_steps: 0,
        })
    }

    fn resumed(
        cfg: &TrainConfig,
        dir: &RunDir,
        progress: Progress,
        ck: &Checkpoint,
    ) -> Result<Self, crate::Error> {
        let EngineState::Sync(s) = &ck.engine else {
            return Err(crate::Error::Config(
                "the checkpoint was written by the ipc engine; resume it with --engine ipc".into(),
            ));
        };
        let mut core = LearnerCore::new(cfg)?;
        core.restore(&ck.core)?;
        let mut env = CartPole::new();
        let obs = env.resume(s.env_state, s.episode_steps);
        Ok(Self {
            core,
            rec: Recorder::resume(dir, cfg.max_env_steps, progress, &ck.recorder)?,
            env,
            obs,
            reset_rng: s.reset_rng.clone(),
            explore_rng: s.explore_rng.clone(),
            ep_return: s.episode_return,
            env_steps: s.env_steps,
        })
    }

    fn checkpoint(&mut self, cfg: &TrainConfig, dir: &RunDir) -> Result<(), crate::Error> {
        let ck = Checkpoint {
            config: cfg.clone(),
            core: self.core.state(cfg.checkpoint_replay),
            recorder: self.rec.state()?,
            engine: EngineState::Sync(SyncState {
                env_state: self.env.state(),
                episode_steps: self.env.episode_steps(),
                episode_return: self.ep_return,
                env_steps: self.env_steps,
                reset_rng: self.reset_rng.clone(),
                explore_rng: self.explore_rng.clone(),
            }),
        };
        checkpoint::write(dir, &ck)?;
        Ok(())
    }
}

/// Trains per `cfg`, writing into `dir`, from the start or from `resume`; returns the
/// end-of-run metrics.
pub fn run(
    cfg: &TrainConfig,
    dir: &RunDir,
    progress: Progress,
    resume: Option<&Checkpoint>,
) -> Result<RunMetrics, crate::Error> {
    crate::signal::install();
    let mut s = match resume {
        Some(ck) => Loop::resumed(cfg, dir, progress, ck)?,
        None => Loop::fresh(cfg, dir, progress)?,
    };
    let mut acts = Activations::new(s.core.online().shape(), 1);
    let mut stop_reason = StopReason::Budget;
    while s.env_steps < cfg.max_env_steps {
        if cfg.max_episodes.is_some_and(|m| s.rec.episodes() >= m) {
            break;
        }
        let epsilon = cfg.schedule.epsilon(s.env_steps);
        let action = s
            .core
            .online()
            .epsilon_greedy(&s.obs, epsilon, &mut s.explore_rng, &mut acts);
        let out = s.env.step(action)?;
        s.core.insert(&Transition {
            obs: s.obs,
            next_obs: out.obs,
            action,
            reward: out.reward,
            terminated: u32::from(out.terminated),
            truncated: u32::from(out.truncated),
        });
        s.env_steps += 1;
        s.ep_return += f64::from(out.reward);
        s.obs = out.obs;
        if out.terminated || out.truncated {
            s.rec
                .episode(s.env_steps, s.ep_return, s.env.episode_steps(), epsilon)?;
            s.ep_return = 0.0;
            s.obs = s.env.reset(&mut s.reset_rng);
        }

        let env_steps = s.env_steps;
        if env_steps > cfg.learning_starts {
            if env_steps.is_multiple_of(cfg.train_frequency) {
                let progress = env_steps as f64 / cfg.max_env_steps as f64;
                s.core
                    .train(cfg.gradient_steps, progress)
                    .map_err(|e| crate::Error::Config(format!("replay: {e}")))?;
            }
            if env_steps.is_multiple_of(cfg.target_update) {
                s.core.sync_target();
            }
        }
        if env_steps.is_multiple_of(cfg.eval_every) {
            let first = s
                .rec
                .evaluate(s.core.online(), cfg, env_steps, s.core.updates())?;
            if first && cfg.until_solved {
                stop_reason = StopReason::Solved;
                break;
            }
        }
        if cfg
            .checkpoint_every
            .is_some_and(|n| env_steps.is_multiple_of(n))
        {
            s.checkpoint(cfg, dir)?;
        }
        if env_steps.is_multiple_of(256) {
            s.rec.tick(env_steps, epsilon, s.core.updates());
            if cfg.max_seconds.is_some_and(|t| s.rec.elapsed() >= t) {
                stop_reason = StopReason::TimeLimit;
                break;
            }
            if crate::signal::termination_requested() {
                stop_reason = StopReason::Interrupted;
                break;
            }
        }
    }
    if cfg.checkpoint_every.is_some() || stop_reason == StopReason::Interrupted {
        s.checkpoint(cfg, dir)?;
    }
    s.rec.finish()?;
    Ok(super::final_metrics(
        cfg,
        &s.core,
        &s.rec,
        stop_reason,
        s.env_steps,
    ))
}
