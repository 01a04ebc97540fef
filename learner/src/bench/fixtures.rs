//! Random transitions, batches and full buffers: the inputs every kernel benchmark times
//! (`learner bench kernels` and the criterion benches of `dqn-benches`), in one place so
//! both measure the same work.

use crate::adam::AdamParams;
use crate::replay::{Batch, PerParams, ReplayBuffer, ReplayError, ReplayKind};
use crate::trainer::{Loss, TrainerConfig};
use dqn_rollout::seed::Rng;
use dqn_wire::{RecordLayout, Transition, WidthError};
use rand::RngExt;

/// Batch size every replay and train-step benchmark uses (the default preset's).
pub const BATCH: usize = 64;

/// The train step every benchmark times: the default loss and optimiser (Huber, Double
/// DQN, gradient norm clipped at 10, Adam at 1e-3, gamma 0.99).
pub fn trainer_config() -> TrainerConfig {
    TrainerConfig {
        adam: AdamParams::with_lr(1e-3),
        gamma: 0.99,
        loss: Loss::Huber,
        double_dqn: true,
        max_grad_norm: Some(10.0),
    }
}

/// A CartPole-shaped transition with random observations.
pub fn random_transition(rng: &mut Rng) -> Transition {
    Transition {
        obs: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
        next_obs: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
        action: rng.random_range(0..2),
        reward: 1.0,
        terminated: u8::from(rng.random_bool(0.05)),
        ..Transition::default()
    }
}

/// The record layout of CartPole's transitions (4 observation values).
pub fn cartpole_layout() -> RecordLayout {
    RecordLayout::new(4).unwrap_or_default()
}

/// A batch of [`BATCH`] random CartPole transitions with unit weights.
pub fn random_batch(rng: &mut Rng) -> Batch {
    let mut b = Batch::with_capacity(cartpole_layout(), BATCH);
    for _ in 0..BATCH {
        b.transitions.push_transition(&random_transition(rng));
        b.indices.push(0);
        b.weights.push(1.0);
    }
    b
}

/// Distinct random observation rows [`filled_buffer`] copies from: drawing every value
/// of a 4096-wide buffer of 10^5 would take longer than the timing.
const ROWS: usize = 256;

/// A buffer of `kind` filled to `capacity` with random transitions of `dim` observation
/// values (4: CartPole's; wider ones take their observations from [`ROWS`] random rows).
pub fn filled_buffer(
    kind: ReplayKind,
    capacity: usize,
    dim: usize,
    rng: &mut Rng,
) -> Result<ReplayBuffer, FixtureError> {
    let layout = RecordLayout::new(dim)?;
    let mut buf = ReplayBuffer::new(kind, capacity, layout, BATCH, PerParams::default())?;
    let rows: Vec<f32> = (0..ROWS * dim)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut one = dqn_wire::Records::with_capacity(layout, 1);
    for i in 0..capacity {
        let t = random_transition(rng);
        if dim == 4 {
            buf.push(&t);
            continue;
        }
        let (a, b) = (i % ROWS, (i * 7 + 3) % ROWS);
        one.clear_as(layout);
        one.push_fields(&t, &rows[a * dim..][..dim], &rows[b * dim..][..dim]);
        buf.push_record(one.get(0));
    }
    Ok(buf)
}

/// Why a benchmark buffer could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FixtureError {
    /// A width no transition carries.
    #[error(transparent)]
    Width(#[from] WidthError),
    /// The buffer refused its sizes.
    #[error(transparent)]
    Replay(#[from] ReplayError),
}

/// TD errors for the priority updates, drawn before the timing starts: drawing 64 of
/// them per call cost a few percent of the update being timed.
#[derive(Debug, Clone)]
pub struct TdErrors {
    pool: Vec<f32>,
    next: usize,
}

impl TdErrors {
    /// Batches of TD errors in the pool, used in turn.
    const BATCHES: usize = 1024;

    /// A pool of TD errors uniform in [0, 2).
    pub fn new(rng: &mut Rng) -> Self {
        let pool = (0..Self::BATCHES * BATCH)
            .map(|_| rng.random_range(0.0..2.0))
            .collect();
        Self { pool, next: 0 }
    }

    /// The next batch's TD errors.
    fn next_batch(&mut self) -> &[f32] {
        let start = self.next * BATCH;
        self.next = (self.next + 1) % Self::BATCHES;
        &self.pool[start..start + BATCH]
    }
}

/// One sample and, for PER, one priority update with the pool's next TD errors: the
/// replay work of one training step.
pub fn sample_and_update(
    buf: &mut ReplayBuffer,
    rng: &mut Rng,
    out: &mut Batch,
    td: &mut TdErrors,
) -> Result<(), ReplayError> {
    buf.sample(BATCH, rng, out);
    if buf.is_prioritized() {
        buf.update_priorities(&out.indices, td.next_batch())?;
    }
    Ok(())
}
