//! The DQN agent on the learner's side of every engine: replay in, gradient steps and
//! target syncs out, with the latency of each part recorded.

use crate::adam::AdamParams;
use crate::config::Hyperparameters;
use crate::metrics::Latency;
use crate::replay::{Batch, ReplayBuffer, ReplayError, ReplaySnapshot};
use crate::trainer::{Trainer, TrainerConfig, Workers, WorkersError};
use dqn_nn::{NetError, QNetwork};
use dqn_rollout::seed::{self, Rng, Stream};
use dqn_wire::{Record, RecordLayout};
use std::time::Instant;

/// Why an agent could not be built or restored.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// The network shape is unusable.
    #[error(transparent)]
    Net(#[from] NetError),
    /// The replay buffer could not be made or refilled.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// The learner's threads could not be started.
    #[error(transparent)]
    Workers(#[from] WorkersError),
    /// The network's input is wider than a transition carries.
    #[error(transparent)]
    Width(#[from] dqn_wire::WidthError),
}

/// What one call of [`Agent::train_step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrainStep {
    /// Replay holds fewer than a batch: nothing was done.
    Skipped,
    /// One gradient step, with its loss and gradient norm (before clipping).
    Done {
        /// Weighted mean loss of the batch.
        loss: f32,
        /// Global gradient norm before clipping.
        grad_norm: f32,
    },
    /// The step produced a non-finite loss, gradient or parameter.
    Diverged {
        /// The batch's loss.
        loss: f32,
        /// The gradient's global norm.
        grad_norm: f32,
    },
}

/// The agent's resumable state: networks, optimiser, counters, sampling stream and
/// (optionally) the replay contents.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentState {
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
pub struct Agent {
    replay: ReplayBuffer,
    trainer: Trainer,
    rng: Rng,
    batch: Batch,
    batch_size: usize,
    tau: f32,
    /// New transitions start at their actor's score (PER with `initial_priority = actor`).
    actor_priorities: bool,
    inserted: u64,
    /// Time of one gradient step (forward, backward, Adam).
    pub train_step: Latency,
    /// Time to draw one batch from replay.
    pub replay_sample: Latency,
    /// Time to write one batch's priorities back (prioritized replay only).
    pub replay_update: Latency,
}

impl Agent {
    /// A fresh agent for `h`, training on `threads` threads: network initialised from the
    /// run seed.
    pub fn new(h: &Hyperparameters, threads: usize) -> Result<Self, AgentError> {
        let shape = h.net_shape()?;
        let layout = RecordLayout::new(shape.input())?;
        let online = QNetwork::init(shape, &mut seed::rng(h.seed, Stream::NetInit, 0));
        let trainer_cfg = TrainerConfig {
            adam: AdamParams::with_lr(h.learning_rate),
            gamma: h.gamma,
            loss: h.loss,
            double_dqn: h.double_dqn,
            max_grad_norm: h.max_grad_norm,
        };
        let mut replay = ReplayBuffer::new(h.replay, h.buffer_size, layout, h.batch_size, h.per)?;
        replay.reserve_terminals(h.terminal_reserve)?;
        Ok(Self {
            replay,
            trainer: Trainer::new(online, trainer_cfg, h.batch_size)
                .with_workers(Workers::new(threads)?),
            rng: seed::rng(h.seed, Stream::Replay, 0),
            batch: Batch::with_capacity(layout, h.batch_size),
            batch_size: h.batch_size,
            tau: h.tau,
            actor_priorities: h.scorer().is_some(),
            inserted: 0,
            train_step: Latency::new(),
            replay_sample: Latency::new(),
            replay_update: Latency::new(),
        })
    }

    /// Stores one transition, at the priority its actor scored if `scored` and the run
    /// takes actors' priorities, else at the largest.
    #[inline]
    pub fn insert(&mut self, r: Record<'_>, scored: bool) {
        if scored && self.actor_priorities {
            self.replay.push_scored(r);
        } else {
            self.replay.push_record(r);
        }
        self.inserted += 1;
    }

    /// The records the run stores: its observation width.
    pub fn layout(&self) -> RecordLayout {
        self.replay.layout()
    }

    /// Transitions inserted so far.
    pub fn inserted(&self) -> u64 {
        self.inserted
    }

    /// True once replay holds a whole batch to train on.
    pub fn can_train(&self) -> bool {
        self.replay.len() >= self.batch_size
    }

    /// Gradient steps taken so far.
    pub fn updates(&self) -> u64 {
        self.trainer.updates()
    }

    /// The network being trained.
    pub fn online(&self) -> &QNetwork {
        self.trainer.online()
    }

    /// One gradient step; `progress` (0..=1) anneals PER's beta. Does nothing while
    /// replay holds fewer than a batch; reports a step that diverged (and then leaves the
    /// priorities alone).
    pub fn train_step(&mut self, progress: f64) -> Result<TrainStep, ReplayError> {
        self.replay.set_progress(progress);
        let t0 = Instant::now();
        if !self
            .replay
            .sample(self.batch_size, &mut self.rng, &mut self.batch)
        {
            return Ok(TrainStep::Skipped);
        }
        let t1 = Instant::now();
        let report = self.trainer.train_step(&self.batch);
        let t2 = Instant::now();
        self.replay_sample.record(t1 - t0);
        self.train_step.record(t2 - t1);
        if !report.finite {
            return Ok(TrainStep::Diverged {
                loss: report.loss,
                grad_norm: report.grad_norm,
            });
        }
        if self.replay.is_prioritized() {
            self.replay
                .update_priorities(&self.batch.indices, self.trainer.td_errors())?;
            self.replay_update.record(t2.elapsed());
        }
        Ok(TrainStep::Done {
            loss: report.loss,
            grad_norm: report.grad_norm,
        })
    }

    /// A copy of the resumable state, with the replay contents if `with_replay`.
    pub fn state(&self, with_replay: bool) -> AgentState {
        let (m, v) = self.trainer.adam().moments();
        AgentState {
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

    /// Puts a checkpoint's state in place of this fresh agent's.
    pub fn restore(&mut self, s: &AgentState) -> Result<(), AgentError> {
        self.trainer.restore(
            &s.online,
            &s.target,
            (&s.adam_m, &s.adam_v, s.adam_steps),
            s.updates,
        )?;
        if let Some(r) = &s.replay {
            self.replay.restore(r)?;
        }
        self.inserted = s.inserted;
        self.rng = s.rng.clone();
        Ok(())
    }

    /// Changes the learning rate from the next gradient step on.
    pub fn set_learning_rate(&mut self, learning_rate: f32) {
        self.trainer.set_learning_rate(learning_rate);
    }

    /// Syncs the target network (hard, or Polyak with the configured tau).
    pub fn sync_target(&mut self) {
        self.trainer.sync_target(self.tau);
    }
}
