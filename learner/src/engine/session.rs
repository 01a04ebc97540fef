//! A run's policy, the same for every engine: what is stored, when training is owed,
//! when the target network syncs, when to evaluate (and stop once solved), when to
//! checkpoint, when a budget or a signal ends the run, and the final metrics. The
//! engines only differ in how transitions arrive; each feeds them in and asks what is due.
//!
//! Cadences count inserted transitions (env steps): a training round of
//! `gradient_steps` updates comes due at every multiple of `train_frequency` past
//! `learning_starts` (a round that finds replay smaller than a batch is skipped), the
//! target syncs at multiples of `target_update` past `learning_starts`, evaluations at
//! multiples of `eval_every`, checkpoints at multiples of `checkpoint_every`.

use super::agent::{Agent, TrainStep};
use super::error::RunError;
use super::eval;
use super::outcome::{Divergence, Evaluation, RunMetrics, StopReason};
use super::recorder::Recorder;
use super::state::EngineState;
use crate::config::{Hyperparameters, TrainConfig};
use crate::engine::checkpoint::{self, Checkpoint};
use crate::progress::Progress;
use crate::rundir::RunDir;
use dqn_rollout::Episode;
use dqn_wire::Record;
use std::time::{Duration, Instant};

/// How often the progress bar is redrawn (and a progress line considered).
const TICK: Duration = Duration::from_millis(100);

/// How a session is run, apart from its config.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunOptions {
    /// How the run shows its progress.
    pub progress: Progress,
    /// Print the run's own lines (its run id, where it listens): a run of a sweep, which
    /// shows nothing of its own, does not.
    pub announce: bool,
    /// Train at all (false: an ingest-only learner, to measure the transport alone).
    pub learn: bool,
    /// Write TensorBoard event files into the run directory.
    pub tensorboard: bool,
}

impl RunOptions {
    /// A learning run with the given progress display, logging to TensorBoard; it
    /// announces itself unless its progress is hidden.
    pub fn new(progress: Progress) -> Self {
        Self {
            progress,
            announce: progress != Progress::Hidden,
            learn: true,
            tensorboard: true,
        }
    }
}

/// Gradient steps between the loss and gradient norm written to TensorBoard (CleanRL
/// logs every 100).
const LOSS_LOG_EVERY: u64 = 100;

/// The first multiple of `every` above `now` that is also above `floor`.
fn next_multiple(now: u64, floor: u64, every: u64) -> u64 {
    let from = now.max(floor);
    (from / every).saturating_add(1).saturating_mul(every)
}

/// The learning rate once the run has solved.
fn solved_learning_rate(h: &Hyperparameters) -> f32 {
    h.learning_rate * h.solved_lr_scale
}

/// One run in progress.
#[derive(Debug)]
pub struct Session<'a> {
    cfg: &'a TrainConfig,
    dir: &'a RunDir,
    learn: bool,
    announce: bool,
    agent: Agent,
    rec: Recorder,
    /// Updates due and not yet done.
    owed: u64,
    next_target: u64,
    next_eval: u64,
    next_checkpoint: u64,
    last_tick: Instant,
    epsilon: f64,
    divergence: Option<Divergence>,
}

impl<'a> Session<'a> {
    /// Opens the run in `dir`, fresh or continuing `resume`; returns the session and the
    /// engine's own state from the checkpoint. A checkpoint of another engine is refused.
    pub fn open(
        cfg: &'a TrainConfig,
        dir: &'a RunDir,
        opts: RunOptions,
        resume: Option<&Checkpoint>,
    ) -> Result<(Self, Option<EngineState>), RunError> {
        let mut agent = Agent::new(&cfg.hyper, cfg.budget.learner_threads)?;
        let max = cfg.budget.max_env_steps;
        let threshold = cfg.hyper.env.spec().reward_threshold;
        let (rec, owed, engine) = match resume {
            None => (
                Recorder::new(dir, max, threshold, opts.progress, opts.tensorboard)?,
                0,
                None,
            ),
            Some(ck) => {
                let written = ck.engine.engine();
                if written != cfg.hyper.engine {
                    return Err(RunError::wrong_engine(written, cfg.hyper.engine));
                }
                agent.restore(&ck.agent)?;
                let rec = Recorder::resume(
                    dir,
                    max,
                    threshold,
                    opts.progress,
                    opts.tensorboard,
                    &ck.recorder,
                    agent.inserted(),
                )?;
                if rec.solved_at().is_some() {
                    agent.set_learning_rate(solved_learning_rate(&cfg.hyper));
                }
                (rec, ck.updates_owed, Some(ck.engine.clone()))
            }
        };
        let (h, at) = (&cfg.hyper, agent.inserted());
        let session = Self {
            cfg,
            dir,
            learn: opts.learn,
            announce: opts.announce,
            owed,
            next_target: next_multiple(at, h.learning_starts, h.target_update),
            // The learner steps only built-in envs: for the others, its actors' episodes
            // stand in.
            next_eval: if !h.env.is_builtin() {
                u64::MAX
            } else {
                next_multiple(at, 0, h.eval_every)
            },
            next_checkpoint: cfg
                .budget
                .checkpoint_every
                .map_or(u64::MAX, |n| next_multiple(at, 0, n)),
            last_tick: Instant::now(),
            epsilon: 0.0,
            divergence: None,
            agent,
            rec,
        };
        Ok((session, engine))
    }

    /// The run's config.
    pub fn config(&self) -> &'a TrainConfig {
        self.cfg
    }

    /// The agent being trained.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// Env steps stored so far.
    pub fn env_steps(&self) -> u64 {
        self.agent.inserted()
    }

    /// Updates due and not yet done.
    pub fn owed(&self) -> u64 {
        self.owed
    }

    /// True once the learner trains, so that every batch it takes is consumed by updates.
    pub fn training_bound(&self) -> bool {
        self.learn && self.agent.inserted() >= self.cfg.hyper.learning_starts
    }

    /// The budget that is used up (env steps, episodes), if one is, or divergence.
    pub fn exhausted(&self) -> Option<StopReason> {
        if self.divergence.is_some() {
            return Some(StopReason::Diverged);
        }
        let b = &self.cfg.budget;
        let episodes_spent = b.max_episodes.is_some_and(|m| self.rec.episodes() >= m);
        (self.agent.inserted() >= b.max_env_steps || episodes_spent).then_some(StopReason::Budget)
    }

    /// Stores one transition (at its actor's priority if `scored` and the run takes
    /// them); a training round may come due.
    pub fn insert(&mut self, r: Record<'_>, scored: bool) {
        self.agent.insert(r, scored);
        let (h, n) = (&self.cfg.hyper, self.agent.inserted());
        if self.learn
            && n > h.learning_starts
            && n.is_multiple_of(h.train_frequency)
            && self.agent.can_train()
        {
            self.owed = self.owed.saturating_add(h.gradient_steps);
        }
    }

    /// Records a finished training episode explored with `epsilon`.
    pub fn episode(&mut self, e: Episode, epsilon: f64) -> Result<(), RunError> {
        self.epsilon = epsilon;
        self.rec
            .episode(self.agent.inserted(), e.ret, e.length, epsilon)?;
        Ok(())
    }

    /// Does up to `steps` of the owed updates; returns how many it did. It stops early
    /// when a signal or the time budget says so, and at a step that diverges (the run
    /// then stops with [`StopReason::Diverged`]).
    pub fn train(&mut self, steps: u64) -> Result<u64, RunError> {
        let progress = self.agent.inserted() as f64 / self.cfg.budget.max_env_steps as f64;
        let mut done = 0;
        while done < steps.min(self.owed) && self.divergence.is_none() {
            if done > 0 && self.interruption().is_some() {
                break;
            }
            match self.agent.train_step(progress)? {
                TrainStep::Skipped => break,
                TrainStep::Done { loss, grad_norm } => {
                    done += 1;
                    if self.agent.updates().is_multiple_of(LOSS_LOG_EVERY) {
                        self.rec.scalars(
                            self.agent.inserted(),
                            &[
                                ("losses/td_loss", f64::from(loss)),
                                ("losses/grad_norm", f64::from(grad_norm)),
                            ],
                        )?;
                    }
                }
                TrainStep::Diverged { loss, grad_norm } => {
                    self.divergence = Some(Divergence {
                        updates: self.agent.updates(),
                        env_steps: self.agent.inserted(),
                        loss,
                        grad_norm,
                    });
                }
            }
        }
        self.owed -= done;
        Ok(done)
    }

    /// Does what is due after the latest inserts and updates: target sync, evaluation,
    /// checkpoint (with the engine's state from `state`), progress; returns a stop reason
    /// when the run is solved (with `until_solved`), out of time, or signalled.
    pub fn due(&mut self, state: &dyn Fn() -> EngineState) -> Result<Option<StopReason>, RunError> {
        if self.divergence.is_some() {
            return Ok(Some(StopReason::Diverged));
        }
        let (h, n) = (&self.cfg.hyper, self.agent.inserted());
        while n >= self.next_target {
            self.agent.sync_target();
            self.next_target = next_multiple(self.next_target, h.learning_starts, h.target_update);
        }
        if n >= self.next_eval {
            self.next_eval = next_multiple(n, 0, h.eval_every);
            if self.evaluate()? && self.cfg.budget.until_solved {
                return Ok(Some(StopReason::Solved));
            }
        }
        if n >= self.next_checkpoint {
            let every = self.cfg.budget.checkpoint_every.unwrap_or(u64::MAX);
            self.next_checkpoint = next_multiple(n, 0, every);
            self.checkpoint(state())?;
        }
        if self.last_tick.elapsed() >= TICK {
            self.last_tick = Instant::now();
            self.rec.tick(n, self.epsilon, self.agent.updates())?;
        }
        Ok(self.interruption())
    }

    /// A stop reason when the wall-clock budget is spent or a signal arrived.
    pub fn interruption(&self) -> Option<StopReason> {
        if dqn_os::signal::termination_requested() {
            return Some(StopReason::Interrupted);
        }
        self.cfg
            .budget
            .max_seconds
            .is_some_and(|t| self.rec.elapsed() >= t)
            .then_some(StopReason::TimeLimit)
    }

    /// Writes an engine's own figures to the run's TensorBoard log at the current env
    /// step.
    pub fn log_scalars(&mut self, scalars: &[(String, f64)]) -> Result<(), RunError> {
        let refs: Vec<(&str, f64)> = scalars.iter().map(|(t, v)| (t.as_str(), *v)).collect();
        Ok(self.rec.scalars(self.agent.inserted(), &refs)?)
    }

    /// Stops the run's clock (its time budget, seconds to solve, the CSVs' wall seconds)
    /// until [`Self::release_clock`]: a run waiting for its actors.
    pub fn hold_clock(&mut self) {
        self.rec.hold_clock();
    }

    /// Starts the run's clock again where it stood.
    pub fn release_clock(&mut self) {
        self.rec.release_clock();
    }

    /// Logs one of the run's own lines (its run id, where it listens), unless the run
    /// does not announce itself (a run of a sweep).
    pub fn announce(&self, line: String) {
        if self.announce {
            tracing::info!("{line}");
        }
    }

    /// One periodic greedy evaluation, timed and recorded; true when it first solves.
    /// The best so far is kept as `best.safetensors`. One that a signal or the time
    /// budget cuts short is not recorded.
    fn evaluate(&mut self) -> Result<bool, RunError> {
        let h = &self.cfg.hyper;
        let t0 = Instant::now();
        let stop = || self.interruption().is_some();
        let net = self.agent.online();
        let r = eval::evaluate(h.env, net, h.eval_episodes, h.seed, 0, &stop)?;
        if r.interrupted {
            return Ok(false);
        }
        let norm = net
            .params()
            .iter()
            .map(|&w| f64::from(w) * f64::from(w))
            .sum::<f64>()
            .sqrt();
        let secs = t0.elapsed().as_secs_f64();
        let (n, updates) = (self.agent.inserted(), self.agent.updates());
        let mut perf = Vec::with_capacity(6);
        for (tags, latency) in [
            (
                ["perf/train_step_us_p50", "perf/train_step_us_p99"],
                &self.agent.train_step,
            ),
            (
                ["perf/replay_sample_us_p50", "perf/replay_sample_us_p99"],
                &self.agent.replay_sample,
            ),
            (
                ["perf/replay_update_us_p50", "perf/replay_update_us_p99"],
                &self.agent.replay_update,
            ),
        ] {
            let p = latency.percentiles();
            if p.count > 0 {
                perf.extend([(tags[0], p.p50), (tags[1], p.p99)]);
            }
        }
        self.rec.scalars(n, &perf)?;
        let news = self.rec.eval(n, updates, &r, norm, secs)?;
        if news.new_best
            && let Some(best) = self.rec.standing().best
        {
            checkpoint::write_policy(self.dir, self.agent.online(), &best)?;
        }
        if news.first_solve {
            self.agent
                .set_learning_rate(solved_learning_rate(&self.cfg.hyper));
        }
        Ok(news.first_solve)
    }

    /// Writes the run's checkpoint.
    fn checkpoint(&mut self, engine: EngineState) -> Result<(), RunError> {
        let ck = Checkpoint {
            config: self.cfg.clone(),
            agent: self.agent.state(self.cfg.hyper.checkpoint_replay),
            recorder: self.rec.state()?,
            engine,
            updates_owed: self.owed,
        };
        checkpoint::write(self.dir, &ck)?;
        Ok(())
    }

    /// Ends the run stopped for `reason`: a last checkpoint (when checkpointing, or when a
    /// signal stopped it; never of a diverged network, so the last finite one is kept),
    /// the final greedy evaluation (which a signal cuts short) and the metrics.
    pub fn finish(
        mut self,
        reason: StopReason,
        engine: EngineState,
    ) -> Result<RunMetrics, RunError> {
        let reason = if self.divergence.is_some() {
            StopReason::Diverged
        } else {
            reason
        };
        let checkpointing = self.cfg.budget.checkpoint_every.is_some();
        if reason != StopReason::Diverged && (checkpointing || reason == StopReason::Interrupted) {
            self.checkpoint(engine)?;
        }
        self.rec.finish()?;
        let h = &self.cfg.hyper;
        let wall_seconds = self.rec.elapsed();
        let episodes = if reason == StopReason::Diverged {
            0
        } else {
            h.final_eval_episodes
        };
        let stop = dqn_os::signal::termination_requested;
        // (where the returns come from, their mean, episodes, cut short by a signal)
        let (evaluation, final_mean, final_episodes, interrupted) = if !h.env.is_builtin() {
            let (mean, n) = self.rec.recent_mean();
            (Evaluation::ActorEpisodes, mean, n, false)
        } else {
            let r = eval::evaluate(
                h.env,
                self.agent.online(),
                episodes,
                h.seed,
                eval::FINAL_EVAL_INDEX,
                &stop,
            )?;
            (Evaluation::Greedy, r.mean, r.episodes, r.interrupted)
        };
        let reason = if interrupted {
            StopReason::Interrupted
        } else {
            reason
        };
        let (a, solved, standing) = (&self.agent, self.rec.solved_at(), self.rec.standing());
        let env_steps = a.inserted();
        Ok(RunMetrics {
            stop_reason: reason,
            solved: solved.is_some(),
            env_steps,
            updates: a.updates(),
            episodes: self.rec.episodes(),
            wall_seconds,
            eval_seconds: self.rec.eval_seconds(),
            env_steps_to_solve: solved.map(|s| s.env_steps),
            episodes_to_solve: solved.map(|s| s.episodes),
            seconds_to_solve: solved.map(|s| s.seconds),
            evaluation,
            final_eval_mean_return: (final_episodes > 0).then_some(final_mean),
            final_eval_episodes: final_episodes,
            best_eval_mean_return: standing.best.map(|b| b.mean_return),
            best_eval_env_step: standing.best.map(|b| b.env_step),
            evals_at_threshold_after_first_solve: standing.stayed_solved(),
            divergence: self.divergence,
            updates_per_second: a.updates() as f64 / wall_seconds.max(1e-9),
            env_steps_per_second: env_steps as f64 / wall_seconds.max(1e-9),
            train_step: a.train_step.percentiles(),
            replay_sample: a.replay_sample.percentiles(),
            replay_update: a.replay_update.percentiles(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::next_multiple;

    #[test]
    fn cadences_fall_on_multiples_past_their_floor() {
        assert_eq!(next_multiple(0, 0, 1000), 1000);
        assert_eq!(next_multiple(999, 0, 1000), 1000);
        assert_eq!(next_multiple(1000, 0, 1000), 2000);
        assert_eq!(next_multiple(0, 1000, 200), 1200);
        assert_eq!(next_multiple(1500, 1000, 200), 1600);
        assert_eq!(next_multiple(5, 0, u64::MAX), u64::MAX);
    }
}
