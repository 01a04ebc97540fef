//! Round trips measured on the learner's clock alone, so that they mean the same for an
//! actor on this host and one on another (whose clock is not comparable): credit round
//! trip (a grant published -> the batch it allowed received) and weights round trip
//! (version v published -> the first batch acted with v received).

use std::collections::VecDeque;

/// Grants remembered per slot: more than any credit window; older ones are forgotten.
const GRANTS_KEPT: usize = 1024;
/// Weights versions whose publish time is remembered.
const VERSIONS_KEPT: usize = 4096;

/// When each slot's batches were granted.
#[derive(Debug)]
pub struct GrantClock {
    /// Per slot: (batches granted in all, when that grant was published), oldest first.
    grants: Vec<VecDeque<(u64, u64)>>,
    /// Per slot: the total granted at the last grant noted.
    last: Vec<u64>,
}

impl GrantClock {
    /// The grants of `slots` slots, none yet.
    pub fn new(slots: usize) -> Self {
        Self {
            grants: (0..slots).map(|_| VecDeque::new()).collect(),
            last: vec![0; slots],
        }
    }

    /// Notes that `slot` may have sent `granted` batches in all since `now_ns`.
    pub fn granted(&mut self, slot: usize, granted: u64, now_ns: u64) {
        let Some(q) = self.grants.get_mut(slot) else {
            return;
        };
        if granted <= self.last[slot] {
            return;
        }
        self.last[slot] = granted;
        if q.len() == GRANTS_KEPT {
            q.pop_front();
        }
        q.push_back((granted, now_ns));
    }

    /// Forgets `slot`'s grants (a new owner counts its batches from 0).
    pub fn reset(&mut self, slot: usize) {
        if let Some(q) = self.grants.get_mut(slot) {
            q.clear();
            self.last[slot] = 0;
        }
    }

    /// The round trip of batch `seq` of `slot`, received at `now_ns`: since the grant
    /// that allowed it (None: not granted as far as the learner remembers).
    pub fn received(&mut self, slot: usize, seq: u64, now_ns: u64) -> Option<u64> {
        let q = self.grants.get_mut(slot)?;
        while q.front().is_some_and(|&(upto, _)| upto <= seq) {
            q.pop_front();
        }
        q.front().map(|&(_, at)| now_ns.saturating_sub(at))
    }
}

/// When each recent weights version was published.
#[derive(Debug)]
pub struct PublishClock {
    ring: Vec<(u64, u64)>,
}

impl Default for PublishClock {
    fn default() -> Self {
        Self {
            ring: vec![(0, 0); VERSIONS_KEPT],
        }
    }
}

impl PublishClock {
    /// Notes that `version` was published at `now_ns`.
    pub fn published(&mut self, version: u64, now_ns: u64) {
        self.ring[(version % VERSIONS_KEPT as u64) as usize] = (version, now_ns);
    }

    /// When `version` was published, if it is recent enough to be remembered.
    pub fn sent_at(&self, version: u64) -> Option<u64> {
        let (v, at) = self.ring[(version % VERSIONS_KEPT as u64) as usize];
        (v == version && version > 0).then_some(at)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_is_timed_from_the_grant_that_allowed_it() {
        let mut c = GrantClock::new(4);
        c.granted(3, 2, 100); // batches 0 and 1
        c.granted(3, 2, 150); // nothing new
        c.granted(3, 3, 200); // batch 2
        assert_eq!(c.received(3, 0, 130), Some(30));
        assert_eq!(c.received(3, 1, 170), Some(70));
        assert_eq!(c.received(3, 2, 260), Some(60));
        assert_eq!(c.received(3, 3, 300), None, "never granted");
        c.reset(3);
        c.granted(3, 1, 400);
        assert_eq!(c.received(3, 0, 410), Some(10));
        assert_eq!(c.received(4, 0, 1), None, "beyond the run's slots");
    }

    #[test]
    fn recent_versions_are_remembered_and_overwritten_ones_are_not() {
        let mut p = PublishClock::default();
        p.published(1, 10);
        p.published(2, 20);
        assert_eq!(p.sent_at(1), Some(10));
        assert_eq!(p.sent_at(0), None);
        p.published(1 + VERSIONS_KEPT as u64, 99);
        assert_eq!(p.sent_at(1), None);
        assert_eq!(p.sent_at(1 + VERSIONS_KEPT as u64), Some(99));
    }
}
