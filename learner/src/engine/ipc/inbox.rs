//! The learner's inbox: every message from an actor, local or remote, checked against
//! the book of peers before anything in it is used. A header that does not hold, a
//! sender that does not own its slot, a remote batch beyond its credit and a batch sent
//! again are counted and dropped; claims are decided; an owner's data is stored (or
//! staged, while the training thread holds the session); a last message frees its slot.

use super::Runner;
use super::ledger::{Admission, Lane, Transport};
use super::peers::Peers;
use super::slots::Decision;
use super::supervise::gone_how;
use crate::engine::error::RunError;
use crate::engine::session::Session;
use dqn_os::clock::monotonic_ns;
use dqn_wire::{
    BatchHeader, Incoming, Kind, RecordSlice, Refusal, RemoteLearnerLink, RemoteMessage,
};

/// The records a payload holds, for the header's count to be checked against; a payload
/// that is no whole number of the run's records (a peer of another width) gets a count
/// no header can carry, so that the book drops it as a wrong length.
fn payload_records(records: Option<RecordSlice<'_>>) -> usize {
    records.map_or(usize::MAX, |r| r.len())
}

/// What a message asks of the learner once the book has taken it in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Verdict {
    /// Counted and dropped: a header that does not hold, a sender that does not own the
    /// slot, a remote batch beyond its credit, a batch sent again.
    Dropped,
    /// A claim accepted: the credits must say so.
    Claimed,
    /// A claim refused, in words for the log: the credits must say so.
    Refused(String),
    /// An owner's data, accounted: its transitions are the session's to store.
    Data,
    /// An owner's last message: its slot is free, the credits must say so.
    Freed,
}

impl Verdict {
    /// True when the change must be published in the credits.
    pub fn changes_credits(&self) -> bool {
        matches!(self, Self::Claimed | Self::Refused(_) | Self::Freed)
    }
}

impl Peers {
    /// Takes in the header of a message of `payload` transitions that came by `via`;
    /// `alive` tells whether a node still runs (for a claim on a dead owner's slot),
    /// `version` is the weights version published last.
    pub fn take(
        &mut self,
        h: &BatchHeader,
        payload: usize,
        via: Transport,
        version: u64,
        alive: &mut impl FnMut(u128) -> bool,
    ) -> Verdict {
        if self.ledger.admit(h, payload) != Admission::Accepted {
            return Verdict::Dropped;
        }
        let remote = via == Transport::Zenoh;
        match h.kind() {
            Some(Kind::Claim) => self.claim(h, via, alive),
            Some(Kind::Data) if self.slots.is_owner(h, remote) => {
                if self.beyond_credit(h, via) || self.ledger.replayed(h) {
                    return Verdict::Dropped;
                }
                let slot = h.actor as usize;
                self.ledger.record(h, monotonic_ns(), version, via);
                self.flow
                    .note_used(slot, self.ledger.used(h.actor, h.generation));
                self.slots.progress(slot, h.env_steps);
                if let Some(o) = self.slots.owner_mut(slot) {
                    o.waiting_since = None;
                }
                Verdict::Data
            }
            Some(Kind::Last) if self.slots.is_owner(h, remote) => {
                let slot = h.actor as usize;
                self.ledger.record(h, monotonic_ns(), version, via);
                let used = self.ledger.used(h.actor, h.generation);
                self.slots.free(slot);
                self.flow.release(slot, used);
                Verdict::Freed
            }
            _ => {
                self.ledger.unclaimed();
                Verdict::Dropped
            }
        }
    }

    /// Takes in a message after the stop order: counted, nothing stored, a slot freed on
    /// a last message; returns true when that was a remote owner's last message (it
    /// waits to see its slot freed before it closes its session).
    pub fn take_after_stop(
        &mut self,
        h: &BatchHeader,
        payload: usize,
        via: Transport,
        version: u64,
    ) -> bool {
        if self.ledger.admit(h, payload) != Admission::Accepted {
            return false;
        }
        if !self.slots.is_owner(h, via == Transport::Zenoh) {
            self.ledger.unclaimed();
            return false;
        }
        if self.beyond_credit(h, via) || (h.kind() == Some(Kind::Data) && self.ledger.replayed(h)) {
            return false;
        }
        self.ledger.record(h, monotonic_ns(), version, via);
        match h.kind() {
            Some(Kind::Data) => {
                self.ledger
                    .actor(h.actor, h.generation)
                    .transitions_discarded += u64::from(h.count);
                false
            }
            Some(Kind::Last) => {
                self.slots.free(h.actor as usize);
                via == Transport::Zenoh
            }
            _ => false,
        }
    }

    /// Refuses a claim without the run secret's tag, so that its sender learns why
    /// (nothing else in it is used, and no slot changes hands); says so in words.
    pub fn refuse_unauthenticated(&mut self, h: &BatchHeader) -> String {
        self.ledger.claim_refused();
        self.slots
            .refuse(h.actor as usize, h.node_id(), Refusal::Secret);
        format!(
            "refused a claim of actor slot {} without the run secret's tag",
            h.actor
        )
    }

    /// Decides a claim that came by `via`.
    fn claim(
        &mut self,
        h: &BatchHeader,
        via: Transport,
        alive: &mut impl FnMut(u128) -> bool,
    ) -> Verdict {
        let slot = h.actor as usize;
        match self
            .slots
            .decide(h, self.expected, via == Transport::Zenoh, alive)
        {
            Decision::Accept {
                generation,
                displaced,
            } => {
                if let Some(old) = displaced {
                    self.lose(slot, old.generation, gone_how(via));
                }
                self.ledger.claimed(h.actor, generation, h.node_id(), via);
                self.flow.own(slot);
                Verdict::Claimed
            }
            Decision::Refuse(why) => {
                self.ledger.claim_refused();
                self.flow.touch(slot);
                Verdict::Refused(format!("refused a claim of actor slot {slot} ({why:?})"))
            }
        }
    }

    /// True (and counted) for a remote owner's batch beyond the credit it was granted:
    /// a peer that does not keep to its credit gets nothing stored.
    fn beyond_credit(&mut self, h: &BatchHeader, via: Transport) -> bool {
        let beyond = via == Transport::Zenoh
            && h.kind() == Some(Kind::Data)
            && h.seq >= self.flow.granted()[h.actor as usize];
        if beyond {
            self.ledger.over_credit();
        }
        beyond
    }
}

impl Runner<'_> {
    /// Takes the next queued message, local first, if any, its data into `session` when
    /// the runner holds it and into the stage otherwise; returns whether there was one.
    pub(super) fn store_next(
        &mut self,
        session: Option<&mut Session<'_>>,
    ) -> Result<bool, RunError> {
        if let Some(batch) = self.link.receive()? {
            self.store(&batch, Transport::Iceoryx2, session)?;
            return Ok(true);
        }
        match self.remote.as_ref().and_then(RemoteLearnerLink::receive) {
            Some(RemoteMessage::Batch(batch)) => self.store(&batch, Transport::Zenoh, session)?,
            Some(RemoteMessage::Malformed(e)) => self.peers.ledger.malformed(&e),
            Some(RemoteMessage::UnauthenticatedClaim(h)) => {
                let line = self.peers.refuse_unauthenticated(&h);
                tracing::warn!("{line}");
                self.publish_credits()?;
            }
            None => return Ok(false),
        }
        Ok(true)
    }

    /// Uses one message that came by `via`: what the book says of it is done; an owner's
    /// data goes straight from shared memory into `session` if given, or is staged.
    fn store(
        &mut self,
        batch: &impl Incoming,
        via: Transport,
        session: Option<&mut Session<'_>>,
    ) -> Result<(), RunError> {
        let h = *batch.header();
        let mut live_nodes = None;
        let (link, remote) = (&self.link, self.remote.as_ref());
        let mut alive = |node: u128| match remote {
            Some(r) if via == Transport::Zenoh => !r.is_gone(node),
            _ => live_nodes
                .get_or_insert_with(|| link.live_nodes().unwrap_or_default())
                .contains(&node),
        };
        let records = RecordSlice::new(batch.words(), self.layout);
        let verdict = self.peers.take(
            &h,
            payload_records(records),
            via,
            self.link.version(),
            &mut alive,
        );
        match (&verdict, records) {
            (Verdict::Data, Some(records)) => {
                if via == Transport::Zenoh {
                    self.remote_acted_with(h.policy_version)?;
                }
                match session {
                    Some(session) => self.insert(session, &h, records)?,
                    None => self.stage.push(&h, records),
                }
            }
            (Verdict::Refused(line), _) => tracing::warn!("{line}"),
            _ => {}
        }
        if verdict.changes_credits() {
            self.publish_credits()?;
        }
        Ok(())
    }

    /// Stores the transitions of an owner's batch in `session`: invalid ones
    /// (non-finite, bad action) are counted and never stored, those past the budget are
    /// counted as discarded.
    pub(super) fn insert(
        &mut self,
        session: &mut Session<'_>,
        h: &BatchHeader,
        records: RecordSlice<'_>,
    ) -> Result<(), RunError> {
        let env = self.cfg.hyper.env.spec();
        let ledger = &mut self.peers.ledger;
        let stats = ledger.actor(h.actor, h.generation);
        let lanes = h.lane_count() as usize;
        let hyper = &self.cfg.hyper;
        let layout = self.layout;
        if stats.running.len() < lanes {
            stats
                .running
                .resize_with(lanes, || Lane::new(hyper.n_step, hyper.gamma, layout));
        }
        for (i, r) in records.iter().enumerate() {
            if session.exhausted().is_some() || session.interruption().is_some() {
                stats.transitions_discarded += 1;
                continue;
            }
            // Actors send single steps; the learner makes the n-step sums.
            if !r.is_valid(&env) || r.steps() != 1 {
                stats.transitions_rejected_by_learner += 1;
                continue;
            }
            let lane = &mut stats.running[i % lanes];
            let mut stored = 0;
            lane.window.push(r, |s| {
                session.insert(s, h.scored == 1);
                stored += 1;
            });
            stats.transitions_stored += stored;
            lane.episode.ret += f64::from(r.reward());
            lane.episode.length += 1;
            if r.episode_end() {
                session.episode(std::mem::take(&mut lane.episode), h.epsilon)?;
            }
        }
        stats.transitions_pending = stats.running.iter().map(|l| l.window.len() as u64).sum();
        Ok(())
    }

    /// Takes in what is still queued on both transports after the stop order; nothing
    /// more is stored.
    pub(super) fn drain(&mut self) {
        loop {
            let mut any = false;
            if let Ok(Some(batch)) = self.link.receive() {
                self.drain_one(&batch, Transport::Iceoryx2);
                any = true;
            }
            match self.remote.as_ref().and_then(RemoteLearnerLink::receive) {
                Some(RemoteMessage::Batch(batch)) => {
                    self.drain_one(&batch, Transport::Zenoh);
                    any = true;
                }
                Some(RemoteMessage::Malformed(e)) => {
                    self.peers.ledger.malformed(&e);
                    any = true;
                }
                Some(RemoteMessage::UnauthenticatedClaim(_)) => {
                    self.peers.ledger.claim_refused();
                    any = true;
                }
                None => {}
            }
            if !any {
                return;
            }
        }
    }

    /// Accounts for one message after the stop order.
    fn drain_one(&mut self, batch: &impl Incoming, via: Transport) {
        let version = self.link.version();
        let records = RecordSlice::new(batch.words(), self.layout);
        if self
            .peers
            .take_after_stop(batch.header(), payload_records(records), via, version)
        {
            self.confirm_last_message();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::peers::fixture::{BATCH, claim, data, last, peers};
    use super::*;

    const N: usize = BATCH as usize;

    fn everyone_alive() -> impl FnMut(u128) -> bool {
        |_| true
    }

    /// The generation the book gave `slot`'s owner.
    fn generation(p: &Peers, slot: usize) -> u32 {
        p.slots.owner(slot).expect("owned").generation
    }

    #[test]
    fn of_two_claims_racing_for_a_slot_the_first_wins_and_the_second_is_told_why() {
        let mut p = peers();
        let mut alive = everyone_alive();
        let v = Transport::Iceoryx2;
        assert_eq!(p.take(&claim(0, 5), 0, v, 0, &mut alive), Verdict::Claimed);
        let second = p.take(&claim(0, 9), 0, v, 0, &mut alive);
        assert_eq!(
            second,
            Verdict::Refused("refused a claim of actor slot 0 (Taken)".into())
        );
        assert!(
            second.changes_credits(),
            "the loser hears of it in the credits"
        );
        assert_eq!(p.slots.owner(0).map(|o| o.node), Some(5));
        let m = p.ledger.metrics();
        assert_eq!(m.claims_refused, 1);
        // The loser's data is nobody's: counted, never stored.
        let g = generation(&p, 0);
        assert_eq!(
            p.take(&data(0, 9, g, 0), N, v, 0, &mut alive),
            Verdict::Dropped
        );
        assert_eq!(p.ledger.metrics().batches_unclaimed, 1);
    }

    #[test]
    fn a_claim_on_a_dead_owners_slot_displaces_it() {
        let mut p = peers();
        let v = Transport::Iceoryx2;
        p.take(&claim(1, 5), 0, v, 0, &mut everyone_alive());
        let first = generation(&p, 1);
        let mut five_is_dead = |n| n != 5;
        assert_eq!(
            p.take(&claim(1, 6), 0, v, 0, &mut five_is_dead),
            Verdict::Claimed
        );
        assert_eq!(p.slots.owner(1).map(|o| o.node), Some(6));
        let m = p.ledger.metrics();
        let old = m
            .actors
            .iter()
            .find(|a| a.index == 1 && a.generation == first)
            .expect("the displaced incarnation is kept");
        assert_eq!(
            old.crashed.as_deref(),
            Some("its process is gone (iceoryx2 node dead)")
        );
    }

    #[test]
    fn a_replayed_batch_is_counted_and_never_stored_twice() {
        let mut p = peers();
        let v = Transport::Iceoryx2;
        let mut alive = everyone_alive();
        p.take(&claim(0, 5), 0, v, 0, &mut alive);
        let g = generation(&p, 0);
        assert_eq!(
            p.take(&data(0, 5, g, 0), N, v, 0, &mut alive),
            Verdict::Data
        );
        assert_eq!(
            p.take(&data(0, 5, g, 1), N, v, 0, &mut alive),
            Verdict::Data
        );
        assert_eq!(
            p.take(&data(0, 5, g, 0), N, v, 0, &mut alive),
            Verdict::Dropped
        );
        let m = p.ledger.metrics();
        assert_eq!(m.batches_replayed, 1);
        assert_eq!(p.slots.steps()[0], 2 * u64::from(BATCH));
    }

    #[test]
    fn a_header_that_does_not_hold_is_dropped_before_anything_is_used() {
        let mut p = peers();
        let v = Transport::Iceoryx2;
        let mut alive = everyone_alive();
        p.take(&claim(0, 5), 0, v, 0, &mut alive);
        let g = generation(&p, 0);
        // Its count says 8 transitions; 7 came.
        assert_eq!(
            p.take(&data(0, 5, g, 0), N - 1, v, 0, &mut alive),
            Verdict::Dropped
        );
        // A slot beyond the run's.
        assert_eq!(p.take(&claim(4, 5), 0, v, 0, &mut alive), Verdict::Dropped);
        assert_eq!(p.ledger.metrics().batches_bad_header, 2);
        assert_eq!(p.slots.steps()[0], 0, "nothing of it was used");
    }

    #[test]
    fn a_remote_batch_beyond_its_credit_is_dropped_and_counted() {
        let mut p = peers();
        let z = Transport::Zenoh;
        let mut alive = everyone_alive();
        assert_eq!(p.take(&claim(2, 7), 0, z, 0, &mut alive), Verdict::Claimed);
        let g = generation(&p, 2);
        p.flow.top_up(1, 1);
        assert_eq!(p.flow.granted()[2], 1);
        assert_eq!(
            p.take(&data(2, 7, g, 0), N, z, 0, &mut alive),
            Verdict::Data
        );
        assert_eq!(
            p.take(&data(2, 7, g, 1), N, z, 0, &mut alive),
            Verdict::Dropped
        );
        assert_eq!(p.ledger.metrics().batches_over_credit, 1);
        // The same slot's batches by the other transport are not its owner's.
        assert_eq!(
            p.take(&data(2, 7, g, 1), N, Transport::Iceoryx2, 0, &mut alive),
            Verdict::Dropped
        );
        assert_eq!(p.ledger.metrics().batches_unclaimed, 1);
    }

    #[test]
    fn a_last_message_frees_the_slot_and_after_the_stop_order_data_is_only_counted() {
        let mut p = peers();
        let (v, z) = (Transport::Iceoryx2, Transport::Zenoh);
        let mut alive = everyone_alive();
        p.take(&claim(0, 5), 0, v, 0, &mut alive);
        p.take(&claim(3, 8), 0, z, 0, &mut alive);
        let (g0, g3) = (generation(&p, 0), generation(&p, 3));
        p.flow.top_up(4, 2);
        assert!(!p.take_after_stop(&data(0, 5, g0, 0), N, v, 0));
        assert_eq!(
            p.take(&last(0, 5, g0, 1), 0, v, 0, &mut alive),
            Verdict::Freed
        );
        assert!(p.slots.owner(0).is_none());
        // A remote owner's last message after the stop order must be confirmed to it.
        assert!(p.take_after_stop(&last(3, 8, g3, 0), 0, z, 0));
        assert!(p.slots.owner(3).is_none());
        let m = p.ledger.metrics();
        let a = m.actors.iter().find(|a| a.index == 0).expect("slot 0");
        assert_eq!(a.transitions_discarded, u64::from(BATCH));
        assert!(a.finished);
    }

    #[test]
    fn a_claim_without_the_run_secret_is_refused_and_changes_no_owner() {
        let mut p = peers();
        p.take(&claim(2, 7), 0, Transport::Zenoh, 0, &mut everyone_alive());
        let line = p.refuse_unauthenticated(&claim(2, 9));
        assert_eq!(
            line,
            "refused a claim of actor slot 2 without the run secret's tag"
        );
        assert_eq!(p.slots.owner(2).map(|o| o.node), Some(7));
        let mut c = dqn_wire::Credits::default();
        p.slots.write_credits(p.flow.granted(), &mut c);
        assert_eq!(c.slots[2].refusal, Refusal::Secret as u32);
    }
}
