//! Replay buffers behind one interface: `none` (the newest transitions only), `uniform`
//! and proportional prioritized replay. Sampled batches land in caller-owned [`Batch`]
//! storage, so sampling allocates nothing.

mod prioritized;
mod recent;
mod sumtree;
mod uniform;

pub use prioritized::{PerParams, Prioritized};
pub use recent::Recent;
pub use sumtree::SumMinTree;
pub use uniform::Uniform;

use dqn_common::Transition;
use dqn_common::seed::Rng;

/// Which replay a run uses.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum ReplayKind {
    /// Train on the newest transitions only (the study's "no experience replay").
    None,
    /// Ring buffer, uniform sampling with replacement.
    Uniform,
    /// Proportional prioritized replay (Schaul et al.) on a sum tree.
    Per,
}

/// Why a replay operation was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    /// Capacity of zero.
    #[error("replay capacity must be >= 1")]
    ZeroCapacity,
    /// A batch larger than the buffer can ever hold.
    #[error("batch size {batch} is larger than the replay capacity {capacity}")]
    BatchTooLarge {
        /// Batch size asked for.
        batch: usize,
        /// Buffer capacity.
        capacity: usize,
    },
    /// A priority that is NaN, infinite or negative.
    #[error("priority {value} for slot {index} is not a finite number >= 0")]
    BadPriority {
        /// Slot index.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// A slot index outside the buffer.
    #[error("slot {index} is outside the buffer (len {len})")]
    BadIndex {
        /// Slot index.
        index: usize,
        /// Current length.
        len: usize,
    },
    /// PER parameters out of range.
    #[error("PER parameter {0}")]
    BadParams(String),
}

/// A sampled batch in caller-owned storage, reused from one batch to the next.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// The transitions, in sampling order.
    pub transitions: Vec<Transition>,
    /// Buffer slot of each transition (for priority updates).
    pub indices: Vec<usize>,
    /// Importance-sampling weight of each transition (1 unless prioritized).
    pub weights: Vec<f32>,
}

impl Batch {
    /// Storage for batches of `size`.
    pub fn with_capacity(size: usize) -> Self {
        Self {
            transitions: Vec::with_capacity(size),
            indices: Vec::with_capacity(size),
            weights: Vec::with_capacity(size),
        }
    }

    /// Number of transitions in the batch.
    pub fn len(&self) -> usize {
        self.transitions.len()
    }

    /// True when the batch holds nothing.
    pub fn is_empty(&self) -> bool {
        self.transitions.is_empty()
    }

    fn clear(&mut self) {
        self.transitions.clear();
        self.indices.clear();
        self.weights.clear();
    }
}

/// A fixed-capacity ring of transitions, shared by every buffer kind.
#[derive(Debug, Clone)]
struct Ring {
    slots: Vec<Transition>,
    capacity: usize,
    next: usize,
}

impl Ring {
    fn new(capacity: usize) -> Result<Self, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        Ok(Self {
            slots: Vec::with_capacity(capacity.min(1 << 20)),
            capacity,
            next: 0,
        })
    }

    /// Stores `t` and returns the slot it went to.
    fn push(&mut self, t: &Transition) -> usize {
        let slot = self.next;
        if self.slots.len() < self.capacity {
            self.slots.push(*t);
        } else {
            self.slots[slot] = *t;
        }
        self.next = (slot + 1) % self.capacity;
        slot
    }

    fn len(&self) -> usize {
        self.slots.len()
    }
}

/// One of the three buffers, chosen at run time.
#[derive(Debug, Clone)]
pub enum ReplayBuffer {
    /// Newest transitions only.
    None(Recent),
    /// Uniform.
    Uniform(Uniform),
    /// Prioritized.
    Per(Prioritized),
}

impl ReplayBuffer {
    /// A buffer of `kind` holding `capacity` transitions, checked against `batch`.
    pub fn new(
        kind: ReplayKind,
        capacity: usize,
        batch: usize,
        per: PerParams,
    ) -> Result<Self, ReplayError> {
        if batch > capacity {
            return Err(ReplayError::BatchTooLarge { batch, capacity });
        }
        Ok(match kind {
            ReplayKind::None => Self::None(Recent::new(capacity)?),
            ReplayKind::Uniform => Self::Uniform(Uniform::new(capacity)?),
            ReplayKind::Per => Self::Per(Prioritized::new(capacity, per)?),
        })
    }

    /// Stores one transition (overwriting the oldest when full).
    #[inline]
    pub fn push(&mut self, t: &Transition) {
        match self {
            Self::None(b) => b.push(t),
            Self::Uniform(b) => b.push(t),
            Self::Per(b) => b.push(t),
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        match self {
            Self::None(b) => b.len(),
            Self::Uniform(b) => b.len(),
            Self::Per(b) => b.len(),
        }
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Fills `out` with `size` transitions; false (and `out` empty) when fewer than `size`
    /// are stored.
    pub fn sample(&mut self, size: usize, rng: &mut Rng, out: &mut Batch) -> bool {
        match self {
            Self::None(b) => b.sample(size, out),
            Self::Uniform(b) => b.sample(size, rng, out),
            Self::Per(b) => b.sample(size, rng, out),
        }
    }

    /// Feeds back the TD errors of the last batch (prioritized replay only).
    pub fn update_priorities(&mut self, indices: &[usize], td: &[f32]) -> Result<(), ReplayError> {
        match self {
            Self::Per(b) => b.update_priorities(indices, td),
            Self::None(_) | Self::Uniform(_) => Ok(()),
        }
    }

    /// Tells prioritized replay how far the run is (0..=1), to anneal beta.
    pub fn set_progress(&mut self, fraction: f64) {
        if let Self::Per(b) = self {
            b.set_progress(fraction);
        }
    }

    /// True when the buffer uses priorities.
    pub fn is_prioritized(&self) -> bool {
        matches!(self, Self::Per(_))
    }
}

#[cfg(test)]
pub(crate) fn transition(tag: f32) -> Transition {
    Transition {
        obs: [tag, 0.0, 0.0, 0.0],
        next_obs: [tag + 0.5, 0.0, 0.0, 0.0],
        action: 1,
        reward: 1.0,
        terminated: 0,
        truncated: 0,
    }
}
