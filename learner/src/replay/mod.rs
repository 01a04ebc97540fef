//! Replay buffers behind one interface: `none` (the newest transitions only), `uniform`
//! and proportional prioritized replay. Sampled batches land in caller-owned [`Batch`]
//! storage, so sampling allocates nothing.

mod descent;
mod node;
mod pages;
mod powers;
mod prefetch;
mod prioritized;
mod recent;
mod sumtree;
mod uniform;

pub use prioritized::{InitialPriority, PerParams, Prioritized};
pub use recent::Recent;
pub use sumtree::SumMinTree;
pub use uniform::Uniform;

use dqn_rollout::seed::Rng;
use dqn_wire::Transition;

/// Largest share of a buffer that may be kept for terminated transitions.
pub const MAX_TERMINAL_RESERVE: f64 = 0.5;

/// Which replay a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "app", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ReplayKind {
    /// Train on the newest transitions only (the study's "no experience replay").
    None,
    /// Ring buffer, uniform sampling with replacement.
    Uniform,
    /// Proportional prioritized replay (Schaul et al.) on a sum tree.
    Per,
}

impl ReplayKind {
    /// The lower-case name used on the command line, in directory names and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Uniform => "uniform",
            Self::Per => "per",
        }
    }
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
    /// A checkpoint's buffer contents do not fit this buffer.
    #[error("replay snapshot: {0}")]
    BadSnapshot(String),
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

/// One ring slot: a transition on a cache line of its own (a 64-byte transition read
/// at random then costs one miss, not two).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Slot(Transition);

// The memory estimate counts one transition per slot.
const _: () = assert!(size_of::<Slot>() == size_of::<Transition>());

/// A fixed-capacity ring of transitions, shared by every buffer kind.
///
/// With a terminal reserve of `r`, a slot holding a terminated transition is passed over
/// (not overwritten) while the ring holds at most `r` of them: once a policy is good,
/// failures become rare and would otherwise leave the buffer, and without them the
/// network forgets where the episode ends and its Q-values drift up.
#[derive(Debug, Clone)]
struct Ring {
    slots: Vec<Slot>,
    capacity: usize,
    next: usize,
    /// Most terminated transitions kept from being overwritten (always < capacity).
    reserve: usize,
    /// Terminated transitions stored.
    terminals: usize,
}

impl Ring {
    fn new(capacity: usize) -> Result<Self, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        let slots = Vec::with_capacity(capacity.min(1 << 20));
        pages::advise_huge(&slots);
        Ok(Self {
            slots,
            capacity,
            next: 0,
            reserve: 0,
            terminals: 0,
        })
    }

    /// Keeps up to `share` of the capacity for terminated transitions.
    fn reserve_terminals(&mut self, share: f64) -> Result<(), ReplayError> {
        if !(0.0..=MAX_TERMINAL_RESERVE).contains(&share) {
            return Err(ReplayError::BadParams(format!(
                "terminal reserve {share} must be in [0, {MAX_TERMINAL_RESERVE}]"
            )));
        }
        // Floor of at most half the capacity: always < capacity.
        self.reserve = (share * self.capacity as f64) as usize;
        Ok(())
    }

    /// Starts loading slot `slot`'s transition into the cache (see [`prefetch::prefetch`]).
    #[inline]
    fn prefetch(&self, slot: usize) {
        prefetch::prefetch(&self.slots[slot]);
    }

    /// The stored slots, in slot order (slot `i` is PER's leaf `i`).
    fn slots(&self) -> &[Slot] {
        &self.slots
    }

    /// Stores `t` and returns the slot it went to.
    fn push(&mut self, t: &Transition) -> usize {
        if self.slots.len() < self.capacity {
            let slot = self.slots.len();
            let grows = slot == self.slots.capacity();
            self.slots.push(Slot(*t));
            if grows {
                pages::advise_huge(&self.slots);
            }
            self.terminals += usize::from(t.terminated != 0);
            self.next = (slot + 1) % self.capacity;
            return slot;
        }
        // Ends: at most `reserve < capacity` slots are protected.
        while self.terminals <= self.reserve && self.slots[self.next].0.terminated != 0 {
            self.next = (self.next + 1) % self.capacity;
        }
        let slot = self.next;
        self.terminals -= usize::from(self.slots[slot].0.terminated != 0);
        self.terminals += usize::from(t.terminated != 0);
        self.slots[slot] = Slot(*t);
        self.next = (slot + 1) % self.capacity;
        slot
    }

    fn len(&self) -> usize {
        self.slots.len()
    }

    /// The transition in `slot` (`< len`).
    #[inline]
    fn get(&self, slot: usize) -> &Transition {
        &self.slots[slot].0
    }
}

/// Everything a buffer holds, for checkpoints: restoring it gives a buffer that samples
/// exactly as the original would.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplaySnapshot {
    /// Stored transitions, in slot order.
    pub transitions: Vec<Transition>,
    /// Slot the next transition goes to.
    pub next: usize,
    /// Priority (`p^alpha`) of each slot (prioritized replay only, else empty).
    pub priorities: Vec<f64>,
    /// Largest raw priority seen (prioritized replay only, else 0).
    pub max_priority: f64,
}

impl Ring {
    fn snapshot(&self) -> ReplaySnapshot {
        ReplaySnapshot {
            transitions: self.slots.iter().map(|s| s.0).collect(),
            next: self.next,
            ..ReplaySnapshot::default()
        }
    }

    /// Takes a snapshot's slots; refuses one that does not fit this ring.
    fn restore(&mut self, s: &ReplaySnapshot) -> Result<(), ReplayError> {
        let len = s.transitions.len();
        let consistent = if len < self.capacity {
            s.next == len
        } else {
            len == self.capacity && s.next < self.capacity
        };
        if !consistent {
            return Err(ReplayError::BadSnapshot(format!(
                "{len} transitions with next slot {} do not fit capacity {}",
                s.next, self.capacity
            )));
        }
        self.slots.clear();
        self.slots.reserve(len);
        pages::advise_huge(&self.slots);
        self.slots.extend(s.transitions.iter().copied().map(Slot));
        self.next = s.next;
        self.terminals = s.transitions.iter().filter(|t| t.terminated != 0).count();
        Ok(())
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
            ReplayKind::Per => {
                let mut p = Prioritized::new(capacity, per)?;
                p.reserve(batch);
                Self::Per(p)
            }
        })
    }

    /// Keeps up to `share` (at most [`MAX_TERMINAL_RESERVE`]) of the capacity for
    /// terminated transitions, which are then passed over when the ring wraps. No effect
    /// on `none`, which trains on the newest transitions only.
    pub fn reserve_terminals(&mut self, share: f64) -> Result<(), ReplayError> {
        match self {
            Self::None(_) => Ok(()),
            Self::Uniform(b) => b.ring.reserve_terminals(share),
            Self::Per(b) => b.ring.reserve_terminals(share),
        }
    }

    /// Stores one transition (overwriting the oldest, reserved terminals aside, when full).
    #[inline]
    pub fn push(&mut self, t: &Transition) {
        match self {
            Self::None(b) => b.push(t),
            Self::Uniform(b) => b.push(t),
            Self::Per(b) => b.push(t),
        }
    }

    /// Stores one transition that its actor scored: prioritized replay starts it at its
    /// score ([`Prioritized::push_scored`]); the others store it as [`Self::push`] does.
    #[inline]
    pub fn push_scored(&mut self, t: &Transition) {
        match self {
            Self::Per(b) => b.push_scored(t),
            _ => self.push(t),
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

    /// A copy of everything stored.
    pub fn snapshot(&self) -> ReplaySnapshot {
        match self {
            Self::None(b) => b.ring.snapshot(),
            Self::Uniform(b) => b.ring.snapshot(),
            Self::Per(b) => b.snapshot(),
        }
    }

    /// Replaces the contents with a snapshot's.
    pub fn restore(&mut self, s: &ReplaySnapshot) -> Result<(), ReplayError> {
        match self {
            Self::None(b) => b.ring.restore(s),
            Self::Uniform(b) => b.ring.restore(s),
            Self::Per(b) => b.restore(s),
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
        obs: [tag, 0.0, 0.0, 0.0, 0.0, 0.0],
        next_obs: [tag + 0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
        action: 1,
        reward: 1.0,
        ..Transition::default()
    }
}

#[cfg(test)]
pub(crate) fn terminal(tag: f32) -> Transition {
    Transition {
        terminated: 1,
        ..transition(tag)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tags(b: &ReplayBuffer) -> Vec<f32> {
        b.snapshot().transitions.iter().map(|t| t.obs[0]).collect()
    }

    #[test]
    fn reserved_terminals_outlive_a_wrap_and_the_rest_keeps_its_order() {
        for kind in [ReplayKind::Uniform, ReplayKind::Per] {
            let mut b = ReplayBuffer::new(kind, 10, 1, PerParams::default()).expect("buffer");
            b.reserve_terminals(0.2).expect("2 of 10 slots");
            b.push(&terminal(-1.0));
            b.push(&terminal(-2.0));
            for i in 0..100 {
                b.push(&transition(i as f32));
            }
            let kept = tags(&b);
            assert!(
                kept.contains(&-1.0) && kept.contains(&-2.0),
                "{kind:?}: {kept:?}"
            );
            let mut rest: Vec<f32> = kept.into_iter().filter(|&t| t >= 0.0).collect();
            rest.sort_by(f32::total_cmp);
            assert_eq!(
                rest,
                (92..100).map(|i| i as f32).collect::<Vec<_>>(),
                "{kind:?}"
            );
        }
    }

    #[test]
    fn terminals_beyond_the_reserve_age_out_like_any_other() {
        let mut b =
            ReplayBuffer::new(ReplayKind::Uniform, 10, 1, PerParams::default()).expect("buffer");
        b.reserve_terminals(0.2).expect("2 of 10 slots");
        for i in 0..5 {
            b.push(&terminal(-(i as f32) - 1.0));
        }
        for i in 0..100 {
            b.push(&transition(i as f32));
        }
        let terminals: Vec<f32> = tags(&b).into_iter().filter(|&t| t < 0.0).collect();
        assert_eq!(terminals.len(), 2, "{terminals:?}");
        let mut plain =
            ReplayBuffer::new(ReplayKind::Uniform, 10, 1, PerParams::default()).expect("buffer");
        for i in 0..5 {
            plain.push(&terminal(-(i as f32) - 1.0));
        }
        for i in 0..100 {
            plain.push(&transition(i as f32));
        }
        assert!(
            tags(&plain).iter().all(|&t| t >= 90.0),
            "no reserve: a plain ring"
        );
    }

    #[test]
    fn a_terminal_reserve_out_of_range_is_refused() {
        let mut b =
            ReplayBuffer::new(ReplayKind::Per, 10, 1, PerParams::default()).expect("buffer");
        for share in [-0.1, 0.51, f64::NAN, f64::INFINITY] {
            assert!(
                matches!(b.reserve_terminals(share), Err(ReplayError::BadParams(_))),
                "{share}"
            );
        }
        b.reserve_terminals(MAX_TERMINAL_RESERVE)
            .expect("the largest share");
        for i in 0..30 {
            b.push(&terminal(i as f32));
        }
        b.push(&transition(99.0));
        assert!(
            tags(&b).contains(&99.0),
            "half the ring stays free for the rest"
        );
    }

    #[test]
    fn prioritized_replay_prices_the_slot_a_reserved_ring_wrote() {
        let mut b = ReplayBuffer::new(ReplayKind::Per, 4, 1, PerParams::default()).expect("buffer");
        b.reserve_terminals(0.25).expect("1 of 4 slots");
        b.push(&terminal(-1.0));
        for i in 0..3 {
            b.push(&transition(i as f32));
        }
        b.update_priorities(&[0, 1, 2, 3], &[0.0; 4])
            .expect("priorities");
        b.push(&transition(7.0));
        let s = b.snapshot();
        assert_eq!(s.transitions[0].obs[0], -1.0, "slot 0 is reserved");
        assert_eq!(s.transitions[1].obs[0], 7.0);
        assert!(s.priorities[1] > s.priorities[0], "{:?}", s.priorities);
    }

    #[test]
    fn a_restored_buffer_samples_exactly_like_the_original() {
        for kind in [ReplayKind::None, ReplayKind::Uniform, ReplayKind::Per] {
            let mut a = ReplayBuffer::new(kind, 37, 8, PerParams::default()).expect("buffer");
            a.reserve_terminals(0.1).expect("reserve");
            for i in 0..50 {
                a.push(&if i % 9 == 0 {
                    terminal(i as f32)
                } else {
                    transition(i as f32)
                });
            }
            let mut rng = dqn_rollout::seed::rng(1, dqn_rollout::seed::Stream::Replay, 0);
            let mut batch = Batch::with_capacity(8);
            assert!(a.sample(8, &mut rng, &mut batch));
            let td: Vec<f32> = (0..8).map(|i| i as f32 * 0.3).collect();
            a.update_priorities(&batch.indices, &td)
                .expect("priorities");
            let mut b = ReplayBuffer::new(kind, 37, 8, PerParams::default()).expect("buffer");
            b.reserve_terminals(0.1).expect("reserve");
            b.restore(&a.snapshot()).expect("restores");
            assert_eq!(b.snapshot(), a.snapshot(), "{kind:?}");
            let (mut ra, mut rb) = (rng.clone(), rng);
            let (mut ba, mut bb) = (Batch::with_capacity(8), Batch::with_capacity(8));
            for _ in 0..5 {
                assert!(a.sample(8, &mut ra, &mut ba) && b.sample(8, &mut rb, &mut bb));
                assert_eq!(ba.indices, bb.indices, "{kind:?}");
                assert_eq!(ba.weights, bb.weights, "{kind:?}");
                a.push(&transition(99.0));
                b.push(&transition(99.0));
            }
            assert_eq!(
                b.snapshot(),
                a.snapshot(),
                "{kind:?}: the reserve held alike"
            );
        }
    }

    #[test]
    fn a_snapshot_that_does_not_fit_is_refused() {
        let mut small =
            ReplayBuffer::new(ReplayKind::Uniform, 4, 1, PerParams::default()).expect("buffer");
        let big = ReplaySnapshot {
            transitions: vec![transition(0.0); 5],
            next: 0,
            ..ReplaySnapshot::default()
        };
        assert!(matches!(
            small.restore(&big),
            Err(ReplayError::BadSnapshot(_))
        ));
        let mut per =
            ReplayBuffer::new(ReplayKind::Per, 4, 1, PerParams::default()).expect("buffer");
        let nan = ReplaySnapshot {
            transitions: vec![transition(0.0); 2],
            next: 2,
            priorities: vec![1.0, f64::NAN],
            max_priority: 1.0,
        };
        assert!(matches!(
            per.restore(&nan),
            Err(ReplayError::BadPriority { index: 1, .. })
        ));
    }
}
