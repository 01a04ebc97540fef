//! Transitions of any observation width, stored at one stride: a run's observation width
//! D (1 to [`MAX_OBS_WIDTH`]) fixes the size of every record, so that replay holds each
//! on whole cache lines of its own and a gather of records costs what their bytes cost.
//!
//! A record is `stride` f32 words: a 4-word head (`action` u32, `reward` f32, `terminated`
//! u8 + `truncated` u8 + `steps` u16, `priority` f32; the integers as the words' bits),
//! the D values of `obs`, the D of `next_obs`, and zeros up to a multiple of 16 words (64
//! bytes). The head's bytes are a [`Transition`]'s last 16, in the same order.

use crate::Transition;
use dqn_env::EnvSpec;

pub use dqn_env::MAX_OBS_WIDTH;

/// Words of a record's head.
const HEAD_WORDS: usize = 4;
/// Words of one 64-byte cache line.
const LINE_WORDS: usize = 16;
/// Lines of a record [`Records::prefetch`] asks for.
pub const PREFETCH_LINES: usize = 4;

/// The size of a run's records, from its observation width.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordLayout {
    dim: usize,
    /// 64-byte lines per record, kept: the hot paths read it per record.
    lines: usize,
}

/// An observation width no record carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("an observation of {0} values: a transition carries 1 to {MAX_OBS_WIDTH}")]
pub struct WidthError(pub usize);

impl RecordLayout {
    /// Records of `dim` observation values (1 to [`MAX_OBS_WIDTH`]).
    pub fn new(dim: usize) -> Result<Self, WidthError> {
        if !(1..=MAX_OBS_WIDTH).contains(&dim) {
            return Err(WidthError(dim));
        }
        Ok(Self {
            dim,
            lines: (HEAD_WORDS + 2 * dim).div_ceil(LINE_WORDS),
        })
    }

    /// The records of a run on `env`: its observation width.
    pub fn of_env(env: dqn_env::EnvId) -> Result<Self, WidthError> {
        Self::new(env.spec().obs_dim)
    }

    /// The observation width.
    pub fn dim(self) -> usize {
        self.dim
    }

    /// f32 words per record: the head and both observations, rounded up to whole
    /// 64-byte lines.
    pub fn stride(self) -> usize {
        self.lines * LINE_WORDS
    }

    /// Bytes per record.
    pub fn bytes(self) -> usize {
        4 * self.stride()
    }

    fn lines(self) -> usize {
        self.lines
    }
}

impl Default for RecordLayout {
    /// One observation value (a placeholder until a buffer learns its run's width).
    fn default() -> Self {
        Self { dim: 1, lines: 1 }
    }
}

/// One stored transition, borrowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record<'a> {
    words: &'a [f32],
    dim: usize,
}

impl<'a> Record<'a> {
    /// Action taken.
    #[inline]
    pub fn action(&self) -> u32 {
        self.words[0].to_bits()
    }

    /// Reward received (over `steps` steps: their discounted sum).
    #[inline]
    pub fn reward(&self) -> f32 {
        self.words[1]
    }

    /// 1 when the episode terminated on this step (no bootstrap).
    #[inline]
    pub fn terminated(&self) -> u8 {
        self.words[2].to_bits() as u8
    }

    /// 1 when the time limit ended the episode on this step (still bootstrapped).
    #[inline]
    pub fn truncated(&self) -> u8 {
        (self.words[2].to_bits() >> 8) as u8
    }

    /// Env steps from `obs` to `next_obs`.
    #[inline]
    pub fn steps(&self) -> u16 {
        (self.words[2].to_bits() >> 16) as u16
    }

    /// The sending actor's score of the step (0 when unscored).
    #[inline]
    pub fn priority(&self) -> f32 {
        self.words[3]
    }

    /// Observation the action was taken in.
    #[inline]
    pub fn obs(&self) -> &'a [f32] {
        &self.words[HEAD_WORDS..HEAD_WORDS + self.dim]
    }

    /// Observation after the step.
    #[inline]
    pub fn next_obs(&self) -> &'a [f32] {
        &self.words[HEAD_WORDS + self.dim..HEAD_WORDS + 2 * self.dim]
    }

    /// True when this step ended its episode, either way.
    #[inline]
    pub fn episode_end(&self) -> bool {
        self.terminated() != 0 || self.truncated() != 0
    }

    /// The record's words: head, observations and padding.
    #[inline]
    pub fn words(&self) -> &'a [f32] {
        self.words
    }

    /// The record as a [`Transition`] when its observations fit one (a built-in env's
    /// width, at most [`dqn_env::MAX_OBS_DIM`]), for the sync engine's checkpoints.
    pub fn to_transition(&self) -> Option<Transition> {
        let mut t = self.head_fields();
        t.obs.get_mut(..self.dim)?.copy_from_slice(self.obs());
        t.next_obs[..self.dim].copy_from_slice(self.next_obs());
        Some(t)
    }

    /// True when the record may be stored in a run on `env`: finite, one of its actions,
    /// 0/1 flags, 1 to [`crate::MAX_N_STEP`] steps, a finite priority >= 0 (the rules
    /// of [`Transition::is_valid`]).
    pub fn is_valid(&self, env: &EnvSpec) -> bool {
        all_finite(&self.words[HEAD_WORDS..HEAD_WORDS + 2 * self.dim])
            && self.reward().is_finite()
            && self.head_fields().fields_valid(env)
    }

    /// The head's fields as a [`Transition`] of zero observations.
    fn head_fields(&self) -> Transition {
        Transition {
            action: self.action(),
            reward: self.reward(),
            terminated: self.terminated(),
            truncated: self.truncated(),
            steps: self.steps(),
            priority: self.priority(),
            ..Transition::default()
        }
    }
}

/// True when no value of `values` is NaN or infinite: no short cut on the first bad one,
/// so that the loop runs as wide as the CPU's vectors (a wide record is checked at the
/// speed it is copied).
#[inline]
fn all_finite(values: &[f32]) -> bool {
    const EXPONENT: u32 = 0x7f80_0000;
    let widest = values
        .iter()
        .fold(0, |m: u32, v| m.max(v.to_bits() & EXPONENT));
    widest != EXPONENT
}

/// Writes the record of `t` (its first `layout.dim()` observation values, 0 beyond its
/// slots) into `out`, one record's words: what an actor stepping a built-in env puts on
/// the wire.
#[inline]
pub fn write_transition(out: &mut [f32], layout: RecordLayout, t: &Transition) {
    let dim = layout.dim;
    out.fill(0.0);
    out[..HEAD_WORDS].copy_from_slice(&head(t));
    let n = dim.min(t.obs.len());
    out[HEAD_WORDS..HEAD_WORDS + n].copy_from_slice(&t.obs[..n]);
    out[HEAD_WORDS + dim..HEAD_WORDS + dim + n].copy_from_slice(&t.next_obs[..n]);
}

/// Writes the record of `t`'s fields beside the observations and `obs`, `next_obs` (of
/// `layout.dim()` values each) into `out`, one record's words, its padding 0.
#[inline]
pub fn write_fields(
    out: &mut [f32],
    layout: RecordLayout,
    t: &Transition,
    obs: &[f32],
    next_obs: &[f32],
) {
    let dim = layout.dim;
    debug_assert!(obs.len() == dim && next_obs.len() == dim && out.len() == layout.stride());
    out[..HEAD_WORDS].copy_from_slice(&head(t));
    out[HEAD_WORDS..HEAD_WORDS + dim].copy_from_slice(obs);
    out[HEAD_WORDS + dim..HEAD_WORDS + 2 * dim].copy_from_slice(next_obs);
    out[HEAD_WORDS + 2 * dim..].fill(0.0);
}

/// Records of one layout in borrowed words (a received batch, in shared memory or
/// decoded): a whole number of records, checked when the view is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordSlice<'a> {
    words: &'a [f32],
    layout: RecordLayout,
}

impl<'a> RecordSlice<'a> {
    /// The records of `layout` in `words`; None unless `words` holds a whole number of
    /// them.
    pub fn new(words: &'a [f32], layout: RecordLayout) -> Option<Self> {
        words
            .len()
            .is_multiple_of(layout.stride())
            .then_some(Self { words, layout })
    }

    /// Records held.
    pub fn len(&self) -> usize {
        self.words.len() / self.layout.stride()
    }

    /// True when no record is held.
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// The records' words.
    pub fn words(&self) -> &'a [f32] {
        self.words
    }

    /// Record `i` (`< len`).
    #[inline]
    pub fn get(&self, i: usize) -> Record<'a> {
        let stride = self.layout.stride();
        Record {
            words: &self.words[i * stride..(i + 1) * stride],
            dim: self.layout.dim,
        }
    }

    /// The `count` records from record `start` on (all within `len`).
    pub fn range(&self, start: usize, count: usize) -> Self {
        let stride = self.layout.stride();
        Self {
            words: &self.words[start * stride..(start + count) * stride],
            layout: self.layout,
        }
    }

    /// The records in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = Record<'a>> + 'a {
        let this = *self;
        (0..this.len()).map(move |i| this.get(i))
    }
}

/// The words of a record's head.
fn head(t: &Transition) -> [f32; HEAD_WORDS] {
    let flags = u32::from(t.terminated) | u32::from(t.truncated) << 8 | u32::from(t.steps) << 16;
    [
        f32::from_bits(t.action),
        t.reward,
        f32::from_bits(flags),
        t.priority,
    ]
}

/// One 64-byte line of records.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(C, align(64))]
struct Line([f32; LINE_WORDS]);

/// Records of one layout, each on whole cache lines, in caller-owned storage that is
/// reused from one fill to the next.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Records {
    layout: RecordLayout,
    lines: Vec<Line>,
}

impl Records {
    /// No records of `layout`, with room for `capacity`.
    pub fn with_capacity(layout: RecordLayout, capacity: usize) -> Self {
        Self {
            layout,
            lines: Vec::with_capacity(capacity.saturating_mul(layout.lines())),
        }
    }

    /// The records' layout.
    pub fn layout(&self) -> RecordLayout {
        self.layout
    }

    /// Records held.
    pub fn len(&self) -> usize {
        self.lines.len() / self.layout.lines()
    }

    /// True when no record is held.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// Records the storage holds without growing.
    pub fn capacity(&self) -> usize {
        self.lines.capacity() / self.layout.lines()
    }

    /// Drops every record and takes `layout` for the next ones, keeping the storage.
    pub fn clear_as(&mut self, layout: RecordLayout) {
        self.lines.clear();
        self.layout = layout;
    }

    /// Room for `more` records beyond those held.
    pub fn reserve(&mut self, more: usize) {
        self.lines.reserve(more.saturating_mul(self.layout.lines()));
    }

    /// Room for exactly `more` records beyond those held (no rounding up).
    pub fn reserve_exact(&mut self, more: usize) {
        self.lines
            .reserve_exact(more.saturating_mul(self.layout.lines()));
    }

    fn words(&self) -> &[f32] {
        // SAFETY: a `Line` is `#[repr(C)]` of 16 f32 and nothing else (size 64, no
        // padding), so the lines are a contiguous run of f32 words.
        unsafe {
            std::slice::from_raw_parts(
                self.lines.as_ptr().cast::<f32>(),
                self.lines.len() * LINE_WORDS,
            )
        }
    }

    fn words_mut(&mut self) -> &mut [f32] {
        // SAFETY: as in `words`, and the borrow is unique.
        unsafe {
            std::slice::from_raw_parts_mut(
                self.lines.as_mut_ptr().cast::<f32>(),
                self.lines.len() * LINE_WORDS,
            )
        }
    }

    /// Record `i` (`< len`).
    #[inline]
    pub fn get(&self, i: usize) -> Record<'_> {
        let stride = self.layout.stride();
        Record {
            words: &self.words()[i * stride..(i + 1) * stride],
            dim: self.layout.dim,
        }
    }

    /// The records in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = Record<'_>> + '_ {
        (0..self.len()).map(|i| self.get(i))
    }

    /// Starts loading record `i` into the cache (nothing for `i >= len`): its first
    /// [`PREFETCH_LINES`] lines at most; the CPU's own prefetcher follows a wider
    /// record's copy.
    #[inline]
    pub fn prefetch(&self, i: usize) {
        let lines = self.layout.lines();
        if lines == 1 {
            if let Some(line) = self.lines.get(i) {
                dqn_os::cache::prefetch(line);
            }
            return;
        }
        let start = i.saturating_mul(lines);
        let end = start.saturating_add(lines.min(PREFETCH_LINES));
        if let Some(run) = self.lines.get(start..end) {
            run.iter().for_each(dqn_os::cache::prefetch);
        }
    }

    /// Appends copies of `src`'s records at `slots` (all `< src.len()`), taking `src`'s
    /// layout when empty: a batch's gather, whole lines at a time.
    #[inline]
    pub fn gather(&mut self, src: &Records, slots: &[usize]) {
        if self.lines.is_empty() {
            self.layout = src.layout;
        }
        debug_assert_eq!(self.layout, src.layout);
        let lines = self.layout.lines();
        self.lines.reserve(slots.len() * lines);
        if lines == 1 {
            self.lines.extend(slots.iter().map(|&s| src.lines[s]));
        } else {
            for &s in slots {
                self.lines
                    .extend_from_slice(&src.lines[s * lines..(s + 1) * lines]);
            }
        }
    }

    /// Appends a copy of `r`, which must have this layout's width.
    #[inline]
    pub fn push(&mut self, r: Record<'_>) {
        debug_assert_eq!(r.dim, self.layout.dim);
        let i = self.len();
        self.grow();
        self.set(i, r);
    }

    /// Appends `t`, its first `dim` observation values (the rest of its slots must be
    /// unused; a record wider than its slots is 0 beyond them).
    #[inline]
    pub fn push_transition(&mut self, t: &Transition) {
        let i = self.len();
        self.grow();
        self.set_transition(i, t);
    }

    fn grow(&mut self) {
        let lines = self.layout.lines();
        self.lines
            .resize(self.lines.len() + lines, Line([0.0; LINE_WORDS]));
    }

    /// Overwrites record `i` (`< len`) with a copy of `r`.
    #[inline]
    pub fn set(&mut self, i: usize, r: Record<'_>) {
        let stride = self.layout.stride();
        self.words_mut()[i * stride..(i + 1) * stride].copy_from_slice(r.words);
    }

    /// Overwrites record `i` (`< len`) with `t`.
    #[inline]
    pub fn set_transition(&mut self, i: usize, t: &Transition) {
        let (layout, stride) = (self.layout, self.layout.stride());
        // Values beyond the transition's slots and the padding are 0, whatever the slot
        // held before.
        write_transition(
            &mut self.words_mut()[i * stride..(i + 1) * stride],
            layout,
            t,
        );
    }

    /// Appends a record of the given fields (observations of this layout's width).
    pub fn push_fields(&mut self, t: &Transition, obs: &[f32], next_obs: &[f32]) {
        let i = self.len();
        self.grow();
        self.set_fields(i, t, obs, next_obs);
    }

    /// Overwrites record `i` (`< len`) with `t`'s fields beside the observations and
    /// `obs`, `next_obs` (of this layout's width).
    #[inline]
    pub fn set_fields(&mut self, i: usize, t: &Transition, obs: &[f32], next_obs: &[f32]) {
        let (layout, stride) = (self.layout, self.layout.stride());
        write_fields(
            &mut self.words_mut()[i * stride..(i + 1) * stride],
            layout,
            t,
            obs,
            next_obs,
        );
    }

    /// Replaces the records with `count` new ones, each written in place by `write`
    /// (given one record's words, zeroed).
    pub fn fill_with(&mut self, count: usize, mut write: impl FnMut(&mut [f32])) {
        let stride = self.layout.stride();
        self.lines.clear();
        self.lines.resize(
            count.saturating_mul(self.layout.lines()),
            Line([0.0; LINE_WORDS]),
        );
        self.words_mut()
            .chunks_exact_mut(stride)
            .for_each(&mut write);
    }

    /// Appends copies of every record of `src` (of this layout).
    pub fn extend_from_slice(&mut self, src: RecordSlice<'_>) {
        debug_assert_eq!(src.layout, self.layout);
        let start = self.lines.len() * LINE_WORDS;
        self.lines.resize(
            self.lines.len() + src.len() * self.layout.lines(),
            Line([0.0; LINE_WORDS]),
        );
        self.words_mut()[start..].copy_from_slice(src.words);
    }

    /// The records as a borrowed view.
    pub fn as_slice(&self) -> RecordSlice<'_> {
        RecordSlice {
            words: self.words(),
            layout: self.layout,
        }
    }

    /// Where the storage lies: its address and the bytes allocated (for advice to the
    /// kernel about its pages).
    pub fn storage(&self) -> (usize, usize) {
        (
            self.lines.as_ptr() as usize,
            self.lines.capacity() * size_of::<Line>(),
        )
    }

    /// Bytes of storage the records take (for memory estimates).
    pub fn bytes_for(layout: RecordLayout, records: usize) -> u64 {
        (layout.bytes() as u64).saturating_mul(records as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_env::EnvId;

    #[test]
    fn strides_are_whole_lines_and_widths_beyond_the_limit_are_refused() {
        for (dim, stride) in [(1, 16), (4, 16), (6, 16), (7, 32), (8, 32), (4096, 8208)] {
            let l = RecordLayout::new(dim).expect("fits");
            assert_eq!(l.stride(), stride, "D = {dim}");
            assert_eq!(l.bytes() % 64, 0);
        }
        assert_eq!(RecordLayout::new(0), Err(WidthError(0)));
        assert_eq!(RecordLayout::new(4097), Err(WidthError(4097)));
        assert_eq!(RecordLayout::new(usize::MAX), Err(WidthError(usize::MAX)));
    }

    #[test]
    fn a_record_reads_back_every_field_at_any_width() {
        for dim in [1, 4, 6, 8, 129, 4096] {
            let layout = RecordLayout::new(dim).expect("fits");
            let mut r = Records::with_capacity(layout, 2);
            let obs: Vec<f32> = (0..dim).map(|i| i as f32).collect();
            let next: Vec<f32> = (0..dim).map(|i| -(i as f32) - 0.5).collect();
            let t = Transition {
                action: 255,
                reward: -1.25,
                terminated: 1,
                truncated: 0,
                steps: 10,
                priority: 3.5,
                ..Transition::default()
            };
            r.push_fields(&t, &obs, &next);
            r.push_fields(&Transition { action: 1, ..t }, &next, &obs);
            assert_eq!(r.len(), 2);
            let a = r.get(0);
            assert_eq!(
                (a.action(), a.reward(), a.terminated(), a.truncated()),
                (255, -1.25, 1, 0)
            );
            assert_eq!((a.steps(), a.priority()), (10, 3.5));
            assert_eq!((a.obs(), a.next_obs()), (&obs[..], &next[..]));
            assert_eq!(r.get(1).obs(), &next[..], "D = {dim}");
            let mut copy = Records::default();
            copy.clear_as(layout);
            copy.push(r.get(1));
            assert_eq!(copy.get(0), r.get(1));
            assert_eq!(
                r.words().as_ptr() as usize % 64,
                0,
                "records start on a cache line"
            );
        }
    }

    #[test]
    fn a_wide_record_with_any_non_finite_value_is_invalid_wherever_it_is() {
        let env = EnvId::external(4096, 2).expect("fits").spec();
        let layout = RecordLayout::new(4096).expect("fits");
        let edge = [f32::MAX, f32::MIN, -0.0, f32::MIN_POSITIVE, 1e-45, -1e-45];
        let obs: Vec<f32> = (0..4096).map(|k| edge[k % edge.len()]).collect();
        let mut r = Records::with_capacity(layout, 1);
        r.push_fields(&Transition::default(), &obs, &obs);
        assert!(r.get(0).is_valid(&env), "finite extremes are valid");
        for at in [0, 1, 4095, 4096, 4097, 8191] {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -f32::NAN] {
                let mut words = r.get(0).words().to_vec();
                words[HEAD_WORDS + at] = bad;
                let slice = RecordSlice::new(&words, layout).expect("one record");
                assert!(!slice.get(0).is_valid(&env), "{bad} at {at}");
            }
        }
    }

    #[test]
    fn record_slices_are_whole_records_and_read_as_the_records_they_copy() {
        let layout = RecordLayout::new(8).expect("fits");
        let mut r = Records::with_capacity(layout, 3);
        r.fill_with(3, |out| {
            let t = Transition::default();
            write_fields(out, layout, &t, &[1.0; 8], &[2.0; 8]);
        });
        let words = r.as_slice().words();
        assert_eq!(words.len(), 3 * layout.stride());
        assert!(RecordSlice::new(&words[1..], layout).is_none());
        assert!(RecordSlice::new(&words[..layout.stride() + 1], layout).is_none());
        let all = RecordSlice::new(words, layout).expect("whole");
        assert_eq!((all.len(), all.range(1, 2).len()), (3, 2));
        assert_eq!(all.get(2), r.get(2));
        let mut copy = Records::with_capacity(layout, 0);
        copy.extend_from_slice(all.range(1, 2));
        assert_eq!(copy.get(1), r.get(2));
        assert!(copy.iter().all(|rec| rec.next_obs() == [2.0; 8]));
        // Padding is zeroed whatever the words held.
        let mut dirty = vec![7.0; layout.stride()];
        write_fields(
            &mut dirty,
            layout,
            &Transition::default(),
            &[1.0; 8],
            &[2.0; 8],
        );
        assert!(dirty[HEAD_WORDS + 16..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn a_transition_keeps_its_env_values_and_its_validity() {
        let t = Transition {
            obs: [1.0, 2.0, 3.0, 4.0, 0.0, 0.0],
            next_obs: [5.0, 6.0, 7.0, 8.0, 0.0, 0.0],
            action: 1,
            reward: 1.0,
            truncated: 1,
            ..Transition::default()
        };
        let cartpole = EnvId::CartPole.spec();
        let mut r = Records::with_capacity(RecordLayout::new(4).expect("fits"), 1);
        r.push_transition(&t);
        let rec = r.get(0);
        assert_eq!(rec.obs(), &t.obs[..4]);
        assert_eq!(rec.next_obs(), &t.next_obs[..4]);
        assert_eq!((rec.truncated(), rec.steps()), (1, 1));
        assert!(rec.is_valid(&cartpole));
        for bad in [
            Transition { action: 2, ..t },
            Transition {
                reward: f32::NAN,
                ..t
            },
            Transition { steps: 0, ..t },
            Transition {
                priority: -1.0,
                ..t
            },
            Transition { terminated: 2, ..t },
        ] {
            r.set_transition(0, &bad);
            assert!(!r.get(0).is_valid(&cartpole), "{bad:?}");
        }
        // A wider record keeps nothing of what its slot held beyond the six values.
        let mut wide = Records::with_capacity(RecordLayout::new(8).expect("fits"), 1);
        wide.push_fields(&t, &[9.0; 8], &[9.0; 8]);
        wide.set_transition(0, &t);
        assert_eq!(wide.get(0).obs(), &[1.0, 2.0, 3.0, 4.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(wide.get(0).next_obs()[6..], [0.0, 0.0]);
    }
}
