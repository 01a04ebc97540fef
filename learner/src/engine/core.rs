//! The learner's side of every engine: replay in, gradient steps and target syncs out,
//! with the latency of each part recorded.

use crate::adam::AdamParams;
use crate::config::TrainConfig;
use crate::metrics::Latency;
use crate::replay::{Batch, ReplayBuffer, ReplayError, ReplaySnapshot};
use crate::trainer::{Trainer, TrainerConfig};
use dqn_common::seed::{self, Rng, Stream};
use dqn_common::{NetShape, QNetwork, Transition};
use std::time::Instant;

/// The learner's resumable state: networks, optimiser, counters, sampling stream and
/// (optionally) the replay contents.
#[derive(Debug, Clone, PartialEq)]
pub struct CoreState {
    /// Online network parameters (flat layout).
    pub online: Vec<f32>,
    /// Target network parameters.
    pub target: Vec<f32>,
    /// Adam's first moments.
    pub adam_m: Vec<f32>,
    /// Adam's second moments.
    pub adam_v: Vec<f32>,
    /// Adam's step count (bias correction).
    pub adam_steps: u64,
    /// Gradient steps taken.
    pub updates: u64,
    /// Transitions inserted.
    pub inserted: u64,
    /// The replay-sampling stream.
    pub rng: Rng,
    /// Replay contents (None: not saved; a resumed run refills the buffer).
    pub replay: Option<ReplaySnapshot>,
}

/// Replay buffer, trainer and their measurements.
#[derive(Debug)]
pub struct LearnerCore {
    replay: ReplayBuffer,
    trainer: Trainer,
    rng: Rng,
    batch: Batch,
    batch_size: usize,
    tau: f32,
    inserted: u64,
    /// Time of one gradient step (forward, backward, Adam).
    pub train_step: Latency,
    /// Time to draw one batch from replay.
    pub replay_sample: Latency,
    /// Time to write one batch's priorities back (prioritized replay only).
    pub replay_update: Latency,
}

impl LearnerCore {
    /// A fresh learner for `cfg`: network initialised from the run seed.
    pub fn new(cfg: &TrainConfig) -> Result<Self, crate::Error> {
        let shape = NetShape::cartpole(&cfg.hidden)?;
        let online = QNetwork::init(shape, &mut seed::rng(cfg.seed, Stream::NetInit, 0));
        let trainer_cfg = TrainerConfig {
            adam: AdamParams::with_lr(cfg.learning_rate),
            gamma: cfg.gamma,
            loss: cfg.loss,
            double_dqn: cfg.double_dqn,
            max_grad_norm: cfg.max_grad_norm,
        };
        let replay = ReplayBuffer::new(cfg.replay, cfg.buffer_size, cfg.batch_size, cfg.per)
            .map_err(|e| crate::Error::Config(e.to_string()))?;
        Ok(Self {
            replay,
            trainer: Trainer::new(online, trainer_cfg, cfg.batch_size),
            rng: seed::rng(cfg.seed, Stream::Replay, 0),
            batch: Batch::with_capacity(cfg.batch_size),
            batch_size: cfg.batch_size,
            tau: cfg.tau,
            inserted: 0,
            train_step: Latency::new(),
            replay_sample: Latency::new(),
            replay_update: Latency::new(),
        })
    }

    /// Stores one transition.
    #[inline]
    pub fn insert(&mut self, t: &Transition) {
        self.replay.push(t);
        self.inserted += 1;
    }

    /// Transitions inserted so far.
    pub fn inserted(&self) -> u64 {
        self.inserted
    }

    /// Gradient steps taken so far.
    pub fn updates(&self) -> u64 {
        self.trainer.updates()
    }

    /// The network being trained.
    pub fn online(&self) -> &QNetwork {
        self.trainer.online()
    }

    /// Runs `steps` gradient steps; `progress` (0..=1) anneals PER's beta. Does nothing
    /// while replay holds fewer than a batch.
    pub fn train(&mut self, steps: u64, progress: f64) -> Result<(), ReplayError> {
        self.replay.set_progress(progress);
        for _ in 0..steps {
            let t0 = Instant::now();
            if !self
                .replay
                .sample(self.batch_size, &mut self.rng, &mut self.batch)
            {
                return Ok(());
            }
            let t1 = Instant::now();
            self.trainer.train_step(&self.batch);
            let t2 = Instant::now();
            self.replay_sample.record(t1 - t0);
            self.train_step.record(t2 - t1);
            if self.replay.is_prioritized() {
                self.replay
                    .update_priorities(&self.batch.indices, self.trainer.td_errors())?;
                self.replay_update.record(t2.elapsed());
            }
        }
        Ok(())
    }

    /// A copy of the resumable state, with the replay contents if `with_replay`.
    pub fn state(&self, with_replay: bool) -> CoreState {
        let (m, v) = self.trainer.adam().moments();
        CoreState {
            online: self.trainer.online().params().to_vec(),
            target: self.trainer.target().params().to_vec(),
            adam_m: m.to_vec(),
            adam_v: v.to_vec(),
            adam_steps: self.trainer.adam().steps(),
            updates: self.trainer.updates(),
            inserted: self.inserted,
            rng: self.rng.clone(),
            replay: with_replay.then(|| self.replay.snapshot()),
        }
    }

    /// Puts a checkpoint's state in place of this fresh core's.
    pub fn restore(&mut self, s: &CoreState) -> Result<(), crate::Error> {
        self.trainer.restore(
            &s.online,
            &s.target,
            (&s.adam_m, &s.adam_v, s.adam_steps),
            s.updates,
        )?;
        if let Some(r) = &s.replay {
            self.replay
                .restore(r)
                .map_err(|e| crate::Error::Config(format!("checkpoint: {e}")))?;
        }
        self.inserted = s.inserted;
        self.rng = s.rng.clone();
        Ok(())
    }

    /// Syncs the target network (hard, or Polyak with the configured tau).
    pub fn sync_target(&mut self) {
        self.trainer.sync_target(self.tau);
    }
}
