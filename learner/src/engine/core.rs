//! The learner's side of every engine: replay in, gradient steps and target syncs out,
//! with the latency of each part recorded.

use crate::adam::AdamParams;
use crate::config::TrainConfig;
use crate::metrics::Latency;
use crate::replay::{Batch, ReplayBuffer, ReplayError};
use crate::trainer::{Trainer, TrainerConfig};
use dqn_common::seed::{self, Rng, Stream};
use dqn_common::{NetShape, QNetwork, Transition};
use std::time::Instant;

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

    /// Syncs the target network (hard, or Polyak with the configured tau).
    pub fn sync_target(&mut self) {
        self.trainer.sync_target(self.tau);
    }
}
