//! Flow control: an actor steps its env only while it holds a credit, and the learner
//! decides how many batches may be in flight. While training-bound it keeps one batch
//! outstanding, granted just before it is needed, so a batch is fresh when sent and
//! never waits in a queue; otherwise (warm-up, ingest-only) a few actors may each have
//! a window of batches in flight. Credits go round-robin over the slots' owners in turns
//! of consecutive grants, whatever their history, so the producing actor stays warm, an
//! actor that joins late is not handed every credit until it catches up, and no actor
//! can crowd another out. Every operation is O(1) per batch (a grant may skip slots
//! without an owner). The ipc runner adds one rule on top: a training-bound learner that
//! has waited 1 ms with nothing to train grants one more batch to an owner holding none,
//! so a slow owner (a Python actor on a slow env) never idles it while another could
//! produce.

/// Consecutive grants one slot gets before the next owner's turn.
const TURN: u64 = 8;

/// The grants of every actor slot.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowControl {
    /// Batches each slot may have sent in total.
    granted: Vec<u64>,
    /// Batches each slot's owner has used (received, or missing from its sequence).
    used: Vec<u64>,
    owned: Vec<bool>,
    owners: usize,
    /// Sum over owned slots of granted - used.
    outstanding: u64,
    /// Where the round-robin continues.
    cursor: usize,
    /// Grants left in each slot's turn.
    turn_left: Vec<u64>,
    /// Slots in their turn (a few: at most one more than can hold credit at once).
    in_turn: Vec<usize>,
    /// Slots whose actors should be woken: their credit or ownership changed.
    changed: Vec<usize>,
}

impl FlowControl {
    /// `slots` slots, none holding credit: a slot gets some when an actor claims it.
    pub fn new(slots: usize) -> Self {
        Self {
            granted: vec![0; slots],
            used: vec![0; slots],
            owned: vec![false; slots],
            owners: 0,
            outstanding: 0,
            cursor: 0,
            turn_left: vec![0; slots],
            in_turn: Vec::with_capacity(slots),
            changed: Vec::with_capacity(slots),
        }
    }

    fn mark(&mut self, slot: usize) {
        if !self.changed.contains(&slot) {
            self.changed.push(slot);
        }
    }

    /// Notes that `slot`'s actor must hear of a change (a claim answered).
    pub fn touch(&mut self, slot: usize) {
        self.mark(slot);
    }

    /// Gives `slot` to a new owner, counting from 0 and holding nothing: it gets credit
    /// in its turn like everyone else (a window handed to every new owner put 2 x N
    /// batches in flight at once when N actors claimed together, and their transit
    /// grew with N while the learner trained through them).
    pub fn own(&mut self, slot: usize) {
        self.release(slot, self.used[slot]);
        self.granted[slot] = 0;
        self.used[slot] = 0;
        self.owned[slot] = true;
        self.owners += 1;
        self.mark(slot);
    }

    /// Ends `slot`'s ownership after its owner used `used` batches: what it was granted
    /// beyond that is taken back.
    pub fn release(&mut self, slot: usize, used: u64) {
        if !self.owned[slot] {
            return;
        }
        self.note_used(slot, used);
        self.outstanding -= self.granted[slot] - self.used[slot];
        self.granted[slot] = self.used[slot];
        self.owned[slot] = false;
        self.turn_left[slot] = 0;
        self.in_turn.retain(|&s| s != slot);
        self.owners -= 1;
        self.mark(slot);
    }

    /// Records that `slot`'s owner has used `used` batches in all.
    pub fn note_used(&mut self, slot: usize, used: u64) {
        if !self.owned[slot] || used <= self.used[slot] {
            return;
        }
        let before = self.granted[slot].saturating_sub(self.used[slot]);
        self.used[slot] = used;
        // An owner may be seen to use more than it was granted (a bad peer): never
        // count below zero outstanding.
        self.granted[slot] = self.granted[slot].max(used);
        self.outstanding -= before - (self.granted[slot] - used);
    }

    /// Batches granted to `slot` and not yet used.
    pub fn outstanding(&self, slot: usize) -> u64 {
        self.granted[slot] - self.used[slot]
    }

    /// Batches granted to owners and not yet used, over all slots.
    pub fn in_flight(&self) -> u64 {
        self.outstanding
    }

    /// Slots with an owner.
    pub fn owners(&self) -> usize {
        self.owners
    }

    /// Grants batches until `want` are outstanding, none holding more than `cap`. Slots
    /// take turns of [`TURN`] grants, round-robin over the owners: an actor in its turn
    /// stays warm (no cold wake-up per batch), and over time every owner gets the same
    /// share. Returns true when anything was granted.
    pub fn top_up(&mut self, want: u64, cap: u64) -> bool {
        let mut changed = false;
        while self.outstanding < want {
            let Some(slot) = self.next_slot(cap) else {
                break;
            };
            self.granted[slot] += 1;
            self.outstanding += 1;
            self.turn_left[slot] -= 1;
            if self.turn_left[slot] == 0 {
                self.in_turn.retain(|&s| s != slot);
            }
            self.mark(slot);
            changed = true;
        }
        changed
    }

    /// The slot to grant to next: one in its turn with room under `cap`, else the next
    /// owner in round-robin order with room, whose turn starts.
    fn next_slot(&mut self, cap: u64) -> Option<usize> {
        let room = |fc: &Self, s: usize| fc.owned[s] && fc.outstanding(s) < cap;
        if let Some(&s) = self.in_turn.iter().find(|&&s| room(self, s)) {
            return Some(s);
        }
        let slots = self.granted.len();
        let s = (0..slots)
            .map(|k| (self.cursor + k) % slots)
            .find(|&s| room(self, s) && self.turn_left[s] == 0)?;
        self.cursor = (s + 1) % slots;
        self.turn_left[s] = TURN;
        self.in_turn.push(s);
        Some(s)
    }

    /// The slots to wake since the last call (drained in place: no allocation per grant).
    pub fn take_changed(&mut self) -> std::vec::Drain<'_, usize> {
        self.changed.drain(..)
    }

    /// The current grants, as published to actors (one per slot).
    pub fn granted(&self) -> &[u64] {
        &self.granted
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Marks everything granted as used, then grants up to `want` (cap 2); returns the
    /// slots granted to, in order.
    fn round(fc: &mut FlowControl, slots: usize, want: u64) -> Vec<usize> {
        for s in 0..slots {
            let g = fc.granted()[s];
            fc.note_used(s, g);
        }
        let before = fc.granted().to_vec();
        fc.take_changed();
        fc.top_up(want, 2);
        (0..slots)
            .flat_map(|s| std::iter::repeat_n(s, (fc.granted()[s] - before[s]) as usize))
            .collect()
    }

    #[test]
    fn owners_take_turns_of_consecutive_grants() {
        let mut fc = FlowControl::new(4);
        for slot in 0..3 {
            fc.own(slot);
        }
        assert_eq!(fc.take_changed().collect::<Vec<_>>(), vec![0, 1, 2]);
        assert_eq!(fc.outstanding(0), 0, "a new owner holds nothing");
        let order: Vec<usize> = (0..3 * TURN).flat_map(|_| round(&mut fc, 3, 1)).collect();
        let turn = TURN as usize;
        let want: Vec<usize> = (0..3).flat_map(|s| std::iter::repeat_n(s, turn)).collect();
        assert_eq!(order, want, "one batch at a time, a turn of {TURN} each");
    }

    #[test]
    fn a_window_is_spread_over_owners_by_the_cap() {
        let mut fc = FlowControl::new(4);
        for slot in 0..4 {
            fc.own(slot);
        }
        assert!(fc.top_up(4, 2));
        let held: Vec<u64> = (0..4).map(|s| fc.outstanding(s)).collect();
        assert_eq!(held, vec![2, 2, 0, 0]);
        assert!(!fc.top_up(4, 2), "four are outstanding");
        // Owners in their turn are served first when their batches come in.
        assert_eq!(round(&mut fc, 4, 4), vec![0, 0, 1, 1]);
    }

    #[test]
    fn a_late_joiner_gets_its_share_not_every_credit() {
        let mut fc = FlowControl::new(4);
        fc.own(0);
        for _ in 0..1000 {
            round(&mut fc, 1, 1);
        }
        fc.own(1);
        let (mut to0, mut to1) = (0u64, 0u64);
        for _ in 0..20 * TURN {
            for s in round(&mut fc, 2, 1) {
                if s == 0 {
                    to0 += 1;
                } else {
                    to1 += 1;
                }
            }
        }
        assert!(to0.abs_diff(to1) <= TURN, "{to0} vs {to1}");
    }

    #[test]
    fn a_released_slot_gets_nothing_and_a_new_owner_starts_afresh() {
        let mut fc = FlowControl::new(4);
        fc.own(0);
        fc.own(1);
        assert!(fc.top_up(4, 2));
        assert_eq!((fc.outstanding(0), fc.outstanding(1)), (2, 2));
        fc.note_used(0, 1);
        fc.release(0, 1);
        assert_eq!((fc.granted()[0], fc.outstanding(0), fc.owners()), (1, 0, 1));
        assert!(fc.top_up(4, 4));
        assert_eq!(fc.granted()[0], 1, "the released slot got nothing");
        assert_eq!(fc.outstanding(1), 4);
        fc.own(0);
        assert_eq!((fc.granted()[0], fc.outstanding(0)), (0, 0));
    }
}
