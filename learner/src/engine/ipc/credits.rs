//! Flow control: an actor steps its env only while it holds a credit, and the learner
//! decides how many batches may be in flight. While training-bound it keeps one batch
//! outstanding, granted just before it is needed, so a batch is fresh when sent and
//! never waits in a queue; otherwise (warm-up, ingest-only) each actor may have a window
//! of batches in flight. Credits go to the live actor with the fewest grants, so no actor
//! can crowd another out.

use dqn_common::wire::MAX_ACTORS;

/// The grants of every actor slot.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowControl {
    /// Batches each slot may have sent in total.
    granted: [u64; MAX_ACTORS],
}

impl Default for FlowControl {
    fn default() -> Self {
        Self::new()
    }
}

impl FlowControl {
    /// No slot holds credit: a slot gets some when an actor claims it.
    pub fn new() -> Self {
        Self {
            granted: [0; MAX_ACTORS],
        }
    }

    /// Gives `slot` a fresh start of `window` credits (its new owner counts from 0).
    pub fn reset(&mut self, slot: usize, window: u64) {
        self.granted[slot] = window;
    }

    /// Takes back what `slot` was granted beyond the `used` batches it delivered.
    pub fn revoke(&mut self, slot: usize, used: u64) {
        self.granted[slot] = self.granted[slot].min(used);
    }

    /// Batches granted to `slot` and not yet used, when it has used `used`.
    pub fn outstanding(&self, slot: usize, used: u64) -> u64 {
        self.granted[slot].saturating_sub(used)
    }

    /// Grants batches, one at a time to the live slot with the fewest grants, until
    /// `want` are outstanding. `live` lists each live slot with the batches it has used.
    /// Returns true when anything was granted.
    pub fn top_up(&mut self, want: u64, live: &[(usize, u64)]) -> bool {
        let mut outstanding: u64 = live
            .iter()
            .map(|&(slot, used)| self.granted[slot].saturating_sub(used))
            .sum();
        let mut changed = false;
        while outstanding < want {
            let Some(&(slot, used)) = live.iter().min_by_key(|(slot, _)| self.granted[*slot])
            else {
                break;
            };
            self.granted[slot] = self.granted[slot].max(used) + 1;
            outstanding += 1;
            changed = true;
        }
        changed
    }

    /// The current grants, as published to actors.
    pub fn granted(&self) -> &[u64; MAX_ACTORS] {
        &self.granted
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credits_go_round_robin_up_to_the_wanted_number() {
        let mut fc = FlowControl::new();
        for slot in 0..3 {
            fc.reset(slot, 1);
        }
        // Every actor starts with one credit: three outstanding.
        assert!(!fc.top_up(3, &[(0, 0), (1, 0), (2, 0)]));
        // Actors 0 and 1 used theirs.
        assert!(fc.top_up(3, &[(0, 1), (1, 1), (2, 0)]));
        assert_eq!(&fc.granted()[..3], &[2, 2, 1]);
        assert!(
            !fc.top_up(1, &[(0, 1), (1, 1), (2, 0)]),
            "one is outstanding"
        );
        assert!(fc.top_up(1, &[(0, 2), (1, 2), (2, 1)]), "none outstanding");
        assert_eq!(&fc.granted()[..3], &[2, 2, 2], "fewest grants goes first");
        assert!(!fc.top_up(1, &[(0, 2), (1, 2), (2, 1)]));
    }

    #[test]
    fn a_dead_slot_gets_nothing_and_a_respawn_starts_afresh() {
        let mut fc = FlowControl::new();
        fc.reset(0, 1);
        fc.reset(1, 1);
        // Slot 0 died (not live): only slot 1 is granted to.
        assert!(fc.top_up(1, &[(1, 1)]));
        assert_eq!(&fc.granted()[..2], &[1, 2]);
        fc.reset(0, 2);
        assert_eq!(fc.granted()[0], 2);
        fc.revoke(1, 1);
        assert_eq!((fc.granted()[1], fc.outstanding(1, 1)), (1, 0));
    }
}
