//! Replay buffers behind one interface: `none` (the newest transitions only), `uniform`
//! and proportional prioritized replay. Sampled batches land in caller-owned [`Batch`]
//! storage, so sampling allocates nothing.

mod descent;
mod node;
mod pages;
mod powers;
mod prioritized;
mod recent;
mod sumtree;
mod uniform;

pub use prioritized::{InitialPriority, PerParams, Prioritized};
pub use recent::Recent;
pub use sumtree::SumMinTree;
pub use uniform::Uniform;

use dqn_rollout::seed::Rng;
use dqn_wire::{Record, RecordLayout, Records, Transition};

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
    /// The transitions, in sampling order, at the buffer's record layout.
    pub transitions: Records,
    /// Buffer slot of each transition (for priority updates).
    pub indices: Vec<usize>,
    /// Importance-sampling weight of each transition (1 unless prioritized).
    pub weights: Vec<f32>,
}

impl Batch {
    /// Storage for batches of `size` records of `layout`.
    pub fn with_capacity(layout: RecordLayout, size: usize) -> Self {
        Self {
            transitions: Records::with_capacity(layout, size),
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

    /// Empties the batch for records of `layout`, keeping its storage.
    fn clear(&mut self, layout: RecordLayout) {
        self.transitions.clear_as(layout);
        self.indices.clear();
        self.weights.clear();
    }
}

/// Asks for huge pages under a ring's records (see [`pages::advise_huge`]).
fn advise(records: &Records) {
    let (start, bytes) = records.storage();
    pages::advise_region(start, bytes);
}

/// A fixed-capacity ring of transitions, shared by every buffer kind.
///
/// With a terminal reserve of `r`, a slot holding a terminated transition is passed over
/// (not overwritten) while the ring holds at most `r` of them: once a policy is good,
/// failures become rare and would otherwise leave the buffer, and without them the
/// network forgets where the episode ends and its Q-values drift up.
#[derive(Debug, Clone)]
struct Ring {
    /// One record per slot, each on cache lines of its own (a transition read at random
    /// costs its lines' misses, never one more).
    slots: Records,
    capacity: usize,
    next: usize,
    /// Most terminated transitions kept from being overwritten (always < capacity).
    reserve: usize,
    /// Terminated transitions stored.
    terminals: usize,
}

impl Ring {
    fn new(capacity: usize, layout: RecordLayout) -> Result<Self, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        // Room for up to 64 MiB of records at once (2^20 CartPole transitions); a
        // larger ring doubles as it fills, up to its capacity and no further, so a buffer
        // is never reserved whole up front.
        let upfront = ((64 << 20) / layout.bytes()).max(1);
        let slots = Records::with_capacity(layout, capacity.min(upfront));
        advise(&slots);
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

    /// Starts loading slot `slot`'s transition into the cache.
    #[inline]
    fn prefetch(&self, slot: usize) {
        self.slots.prefetch(slot);
    }

    /// The stored slots, in slot order (slot `i` is PER's leaf `i`).
    fn slots(&self) -> &Records {
        &self.slots
    }

    fn layout(&self) -> RecordLayout {
        self.slots.layout()
    }

    /// The slot the next transition goes to, making room for it: a new one while the
    /// ring fills, else the oldest not kept as a reserved terminal. Counts `terminated`
    /// in and the overwritten slot's out.
    fn claim(&mut self, terminated: bool) -> (usize, bool) {
        let fresh = self.slots.len() < self.capacity;
        let slot = if fresh {
            self.slots.len()
        } else {
            // Ends: at most `reserve < capacity` slots are protected.
            while self.terminals <= self.reserve && self.slots.get(self.next).terminated() != 0 {
                self.next = (self.next + 1) % self.capacity;
            }
            self.terminals -= usize::from(self.slots.get(self.next).terminated() != 0);
            self.next
        };
        self.terminals += usize::from(terminated);
        self.next = (slot + 1) % self.capacity;
        (slot, fresh)
    }

    /// Notes that the storage may have moved (it grew): huge pages asked for again.
    fn grew(&mut self, capacity_before: usize) {
        if self.slots.capacity() != capacity_before {
            advise(&self.slots);
        }
    }

    /// Puts one transition in the next slot: `append` writes it at the end while the
    /// ring fills, `overwrite` into the slot it takes after; returns the slot.
    fn store(
        &mut self,
        terminated: bool,
        append: impl FnOnce(&mut Records),
        overwrite: impl FnOnce(&mut Records, usize),
    ) -> usize {
        let (slot, fresh) = self.claim(terminated);
        if fresh {
            let before = self.slots.capacity();
            let len = self.slots.len();
            if len == before {
                // Doubling, but never past the ring's capacity.
                self.slots
                    .reserve_exact(len.max(1).min(self.capacity - len));
            }
            append(&mut self.slots);
            self.grew(before);
        } else {
            overwrite(&mut self.slots, slot);
        }
        slot
    }

    /// Stores `t` and returns the slot it went to.
    fn push(&mut self, t: &Transition) -> usize {
        self.store(
            t.terminated != 0,
            |r| r.push_transition(t),
            |r, slot| r.set_transition(slot, t),
        )
    }

    /// Stores a copy of `r` (of the ring's layout) and returns the slot it went to.
    fn push_record(&mut self, rec: Record<'_>) -> usize {
        self.store(
            rec.terminated() != 0,
            |r| r.push(rec),
            |r, slot| r.set(slot, rec),
        )
    }

    fn len(&self) -> usize {
        self.slots.len()
    }
}

/// Everything a buffer holds, for checkpoints: restoring it gives a buffer that samples
/// exactly as the original would.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplaySnapshot {
    /// Stored transitions, in slot order, at the buffer's record layout.
    pub transitions: Records,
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
            transitions: self.slots.clone(),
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
        if s.transitions.layout() != self.layout() {
            return Err(ReplayError::BadSnapshot(format!(
                "transitions of {} observation values for a buffer of {}",
                s.transitions.layout().dim(),
                self.layout().dim()
            )));
        }
        self.slots.clear_as(self.layout());
        self.slots.reserve(len);
        advise(&self.slots);
        s.transitions.iter().for_each(|r| self.slots.push(r));
        self.next = s.next;
        self.terminals = s.transitions.iter().filter(|t| t.terminated() != 0).count();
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
    /// A buffer of `kind` holding `capacity` transitions of `layout`, checked against
    /// `batch`.
    pub fn new(
        kind: ReplayKind,
        capacity: usize,
        layout: RecordLayout,
        batch: usize,
        per: PerParams,
    ) -> Result<Self, ReplayError> {
        if batch > capacity {
            return Err(ReplayError::BatchTooLarge { batch, capacity });
        }
        Ok(match kind {
            ReplayKind::None => Self::None(Recent::new(capacity, layout)?),
            ReplayKind::Uniform => Self::Uniform(Uniform::new(capacity, layout)?),
            ReplayKind::Per => {
                let mut p = Prioritized::new(capacity, layout, per)?;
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

    /// Stores a copy of one record (of the buffer's layout), as [`Self::push`] does.
    #[inline]
    pub fn push_record(&mut self, r: Record<'_>) {
        match self {
            Self::None(b) => {
                b.ring.push_record(r);
            }
            Self::Uniform(b) => {
                b.ring.push_record(r);
            }
            Self::Per(b) => b.push_record(r),
        }
    }

    /// The layout of the records stored.
    pub fn layout(&self) -> RecordLayout {
        match self {
            Self::None(b) => b.ring.layout(),
            Self::Uniform(b) => b.ring.layout(),
            Self::Per(b) => b.ring.layout(),
        }
    }

    /// Stores one transition that its actor scored: prioritized replay starts it at its
    /// score ([`Prioritized::push_scored`]); the others store it as [`Self::push_record`]
    /// does.
    #[inline]
    pub fn push_scored(&mut self, r: Record<'_>) {
        match self {
            Self::Per(b) => b.push_scored(r),
            _ => self.push_record(r),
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

/// The layout of the tests' transitions: six observation values, so that any
/// [`Transition`] keeps all of them.
#[cfg(test)]
pub(crate) fn test_layout() -> RecordLayout {
    RecordLayout::new(6).expect("six values fit")
}

/// `ts` as records of [`test_layout`].
#[cfg(test)]
pub(crate) fn records(ts: &[Transition]) -> Records {
    let mut r = Records::with_capacity(test_layout(), ts.len());
    ts.iter().for_each(|t| r.push_transition(t));
    r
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
        b.snapshot()
            .transitions
            .iter()
            .map(|t| t.obs()[0])
            .collect()
    }

    #[test]
    fn reserved_terminals_outlive_a_wrap_and_the_rest_keeps_its_order() {
        for kind in [ReplayKind::Uniform, ReplayKind::Per] {
            let mut b = ReplayBuffer::new(kind, 10, test_layout(), 1, PerParams::default())
                .expect("buffer");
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
        let mut b = ReplayBuffer::new(
            ReplayKind::Uniform,
            10,
            test_layout(),
            1,
            PerParams::default(),
        )
        .expect("buffer");
        b.reserve_terminals(0.2).expect("2 of 10 slots");
        for i in 0..5 {
            b.push(&terminal(-(i as f32) - 1.0));
        }
        for i in 0..100 {
            b.push(&transition(i as f32));
        }
        let terminals: Vec<f32> = tags(&b).into_iter().filter(|&t| t < 0.0).collect();
        assert_eq!(terminals.len(), 2, "{terminals:?}");
        let mut plain = ReplayBuffer::new(
            ReplayKind::Uniform,
            10,
            test_layout(),
            1,
            PerParams::default(),
        )
        .expect("buffer");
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
        let mut b = ReplayBuffer::new(ReplayKind::Per, 10, test_layout(), 1, PerParams::default())
            .expect("buffer");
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
        let mut b = ReplayBuffer::new(ReplayKind::Per, 4, test_layout(), 1, PerParams::default())
            .expect("buffer");
        b.reserve_terminals(0.25).expect("1 of 4 slots");
        b.push(&terminal(-1.0));
        for i in 0..3 {
            b.push(&transition(i as f32));
        }
        b.update_priorities(&[0, 1, 2, 3], &[0.0; 4])
            .expect("priorities");
        b.push(&transition(7.0));
        let s = b.snapshot();
        assert_eq!(s.transitions.get(0).obs()[0], -1.0, "slot 0 is reserved");
        assert_eq!(s.transitions.get(1).obs()[0], 7.0);
        assert!(s.priorities[1] > s.priorities[0], "{:?}", s.priorities);
    }

    #[test]
    fn a_restored_buffer_samples_exactly_like_the_original() {
        for kind in [ReplayKind::None, ReplayKind::Uniform, ReplayKind::Per] {
            let mut a = ReplayBuffer::new(kind, 37, test_layout(), 8, PerParams::default())
                .expect("buffer");
            a.reserve_terminals(0.1).expect("reserve");
            for i in 0..50 {
                a.push(&if i % 9 == 0 {
                    terminal(i as f32)
                } else {
                    transition(i as f32)
                });
            }
            let mut rng = dqn_rollout::seed::rng(1, dqn_rollout::seed::Stream::Replay, 0);
            let mut batch = Batch::with_capacity(test_layout(), 8);
            assert!(a.sample(8, &mut rng, &mut batch));
            let td: Vec<f32> = (0..8).map(|i| i as f32 * 0.3).collect();
            a.update_priorities(&batch.indices, &td)
                .expect("priorities");
            let mut b = ReplayBuffer::new(kind, 37, test_layout(), 8, PerParams::default())
                .expect("buffer");
            b.reserve_terminals(0.1).expect("reserve");
            b.restore(&a.snapshot()).expect("restores");
            assert_eq!(b.snapshot(), a.snapshot(), "{kind:?}");
            let (mut ra, mut rb) = (rng.clone(), rng);
            let (mut ba, mut bb) = (
                Batch::with_capacity(test_layout(), 8),
                Batch::with_capacity(test_layout(), 8),
            );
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
    fn every_buffer_stores_and_samples_records_of_any_width() {
        for dim in [1, 8, 129, 4096] {
            let layout = RecordLayout::new(dim).expect("fits");
            let row =
                |tag: usize| -> Vec<f32> { (0..dim).map(|i| (tag * dim + i) as f32).collect() };
            let mut src = Records::with_capacity(layout, 20);
            for tag in 0..20 {
                let t = Transition {
                    action: tag as u32 % 2,
                    reward: tag as f32,
                    terminated: u8::from(tag % 7 == 0),
                    ..Transition::default()
                };
                src.push_fields(&t, &row(tag), &row(tag + 100));
            }
            for kind in [ReplayKind::None, ReplayKind::Uniform, ReplayKind::Per] {
                let mut b =
                    ReplayBuffer::new(kind, 16, layout, 4, PerParams::default()).expect("buffer");
                src.iter().for_each(|r| b.push_record(r));
                assert_eq!((b.len(), b.layout()), (16, layout));
                let mut rng = dqn_rollout::seed::rng(3, dqn_rollout::seed::Stream::Replay, 0);
                let mut batch = Batch::default();
                assert!(b.sample(4, &mut rng, &mut batch), "{kind:?} D = {dim}");
                assert_eq!(batch.transitions.layout(), layout);
                for r in batch.transitions.iter() {
                    // Every field of the record it came from, whole.
                    let tag = r.reward() as usize;
                    assert!(tag >= 4, "{kind:?}: slot of an overwritten record");
                    assert_eq!(r, src.get(tag), "{kind:?} D = {dim}");
                    assert_eq!(r.next_obs(), &row(tag + 100)[..]);
                }
                let snap = b.snapshot();
                let mut again =
                    ReplayBuffer::new(kind, 16, layout, 4, PerParams::default()).expect("buffer");
                again.restore(&snap).expect("same width");
                assert_eq!(again.snapshot(), snap);
                let mut other = ReplayBuffer::new(
                    kind,
                    16,
                    RecordLayout::new(dim % 4096 + 1).expect("fits"),
                    4,
                    PerParams::default(),
                )
                .expect("buffer");
                assert!(
                    matches!(other.restore(&snap), Err(ReplayError::BadSnapshot(_))),
                    "another width is refused"
                );
            }
        }
    }

    #[test]
    fn a_wide_ring_reserves_64_mib_then_grows_to_its_capacity_and_no_further() {
        // 32,832-byte records: 2,044 fit in 64 MiB.
        let layout = RecordLayout::new(4096).expect("fits");
        let mut u = Uniform::new(3000, layout).expect("buffer");
        assert_eq!(u.ring.slots.capacity(), 2044);
        for i in 0..3500 {
            u.push(&transition(i as f32));
        }
        assert_eq!((u.len(), u.ring.slots.capacity()), (3000, 3000));
    }

    #[test]
    fn a_snapshot_that_does_not_fit_is_refused() {
        let mut small = ReplayBuffer::new(
            ReplayKind::Uniform,
            4,
            test_layout(),
            1,
            PerParams::default(),
        )
        .expect("buffer");
        let big = ReplaySnapshot {
            transitions: records(&[transition(0.0); 5]),
            next: 0,
            ..ReplaySnapshot::default()
        };
        assert!(matches!(
            small.restore(&big),
            Err(ReplayError::BadSnapshot(_))
        ));
        let mut per = ReplayBuffer::new(ReplayKind::Per, 4, test_layout(), 1, PerParams::default())
            .expect("buffer");
        let nan = ReplaySnapshot {
            transitions: records(&[transition(0.0); 2]),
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
