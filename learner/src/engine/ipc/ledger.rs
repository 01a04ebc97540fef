//! Per-actor accounting of everything that crosses the transport: every header is
//! checked before it is used, and nothing is lost without being counted.

use crate::metrics::{Counts, Latency, Percentiles};
use dqn_common::wire::{BatchHeader, LAYOUT_VERSION};

/// What one actor process (one incarnation of an actor slot) sent and what arrived.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ActorStats {
    /// Actor index (its slot).
    pub index: u32,
    /// Incarnation: 0 for the first process in the slot, a new number per respawn.
    pub generation: u32,
    /// Batches the actor reports it sent (from its last message; else the highest seen
    /// sequence number + 1).
    pub batches_sent: u64,
    /// Batches received.
    pub batches_received: u64,
    /// Batches missing from the sequence.
    pub batches_dropped: u64,
    /// Transitions received.
    pub transitions_received: u64,
    /// The actor's env steps, from its latest header.
    pub env_steps: u64,
    /// Env steps per second between its first and latest batch.
    pub env_steps_per_second: f64,
    /// Whether its last message arrived.
    pub finished: bool,
    /// How the process ended, when it died before being told to stop.
    pub crashed: Option<String>,
    /// Transitions the actor refused as non-finite (never sent).
    pub transitions_rejected_by_actor: u64,
    /// Transitions the learner refused as invalid (never stored).
    pub transitions_rejected_by_learner: u64,
    /// Newest weights version it acted with.
    pub last_policy_version: u64,
    #[serde(skip)]
    next_seq: u64,
    #[serde(skip)]
    first_ns: u64,
    #[serde(skip)]
    last_ns: u64,
    #[serde(skip)]
    batch_size: u64,
    #[serde(skip)]
    pub(crate) episode_return: f64,
    #[serde(skip)]
    pub(crate) episode_length: u32,
}

/// Transport totals and latency distributions, added to `metrics.json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PipelineMetrics {
    /// Transitions the actors sent.
    pub transitions_sent: u64,
    /// Transitions received by the learner.
    pub transitions_received: u64,
    /// Transitions in batches missing from the sequences.
    pub transitions_dropped: u64,
    /// Transitions refused as invalid (non-finite values, bad action), by actors or the
    /// learner: counted, never stored.
    pub transitions_rejected: u64,
    /// Batches refused for another message layout.
    pub batches_bad_layout: u64,
    /// Batches refused for a header that does not hold (an actor index beyond the run's
    /// slots, a count that is not the payload's length).
    pub batches_bad_header: u64,
    /// Actor processes respawned after dying mid-run.
    pub actor_restarts: u64,
    /// Per actor.
    pub actors: Vec<ActorStats>,
    /// Actor send -> learner receive, in microseconds.
    pub batch_transit_us: Percentiles,
    /// Learner publish -> applied by an actor, in microseconds.
    pub weight_staleness_us: Percentiles,
    /// Learner weights version minus the version a batch was acted with.
    pub policy_lag: Percentiles,
}

/// Whether a received batch may be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// Its header holds: account for it and use it.
    Accepted,
    /// Another message layout: counted and dropped.
    BadLayout,
    /// A header that does not hold: counted and dropped.
    BadHeader,
}

/// Accounting for all actors of a run.
#[derive(Debug)]
pub struct Ledger {
    /// Every incarnation seen, in order of appearance.
    actors: Vec<ActorStats>,
    slots: usize,
    bad_layout: u64,
    bad_header: u64,
    restarts: u64,
    /// Send -> receive latency of every batch.
    transit: Latency,
    /// Publish -> applied latency reported by actors.
    staleness: Latency,
    /// Policy lag of every batch, in versions.
    lag: Counts,
}

impl Ledger {
    /// Accounting for `actors` spawned actors of incarnation `generation` in a run with
    /// `slots` actor slots.
    pub fn new(actors: usize, generation: u32, slots: usize) -> Self {
        Self {
            actors: (0..actors as u32)
                .map(|index| ActorStats {
                    index,
                    generation,
                    ..ActorStats::default()
                })
                .collect(),
            slots,
            bad_layout: 0,
            bad_header: 0,
            restarts: 0,
            transit: Latency::new(),
            staleness: Latency::new(),
            lag: Counts::new(),
        }
    }

    /// Checks a received header against its payload of `payload_len` transitions before
    /// anything of it is used; a refusal is counted.
    pub fn admit(&mut self, h: &BatchHeader, payload_len: usize) -> Admission {
        if h.layout != LAYOUT_VERSION {
            self.bad_layout += 1;
            return Admission::BadLayout;
        }
        let slot_ok = h.slot().is_some_and(|s| s < self.slots);
        let count_ok = h.count as usize == payload_len && (!h.is_last() || payload_len == 0);
        if !(slot_ok && count_ok) {
            self.bad_header += 1;
            return Admission::BadHeader;
        }
        Admission::Accepted
    }

    /// The stats of incarnation `generation` of actor `index`, added on first sight (an
    /// actor that joined by hand, or a respawn).
    pub fn actor(&mut self, index: u32, generation: u32) -> &mut ActorStats {
        let pos = match self
            .actors
            .iter()
            .position(|a| a.index == index && a.generation == generation)
        {
            Some(p) => p,
            None => {
                self.actors.push(ActorStats {
                    index,
                    generation,
                    ..ActorStats::default()
                });
                self.actors.len() - 1
            }
        };
        &mut self.actors[pos]
    }

    /// Marks incarnation `generation` of actor `index` as dead (`how` it ended).
    pub fn crashed(&mut self, index: u32, generation: u32, how: String) {
        self.actor(index, generation).crashed = Some(how);
    }

    /// Registers the respawn of actor `index` as `generation`, whose sequence starts at 0.
    pub fn respawned(&mut self, index: u32, generation: u32) {
        self.restarts += 1;
        self.actor(index, generation);
    }

    /// Records one admitted header at `now_ns` while weights `version` are current.
    pub fn record(&mut self, h: &BatchHeader, now_ns: u64, version: u64) {
        self.transit
            .record_nanos(now_ns.saturating_sub(h.send_time_ns));
        if h.weight_staleness_ns > 0 {
            self.staleness.record_nanos(h.weight_staleness_ns);
        }
        if !h.is_last() {
            self.lag.record(version.saturating_sub(h.policy_version));
        }
        let a = self.actor(h.actor, h.generation);
        a.transitions_rejected_by_actor = a.transitions_rejected_by_actor.max(h.rejected);
        if h.seq > a.next_seq {
            a.batches_dropped += h.seq - a.next_seq;
        }
        a.next_seq = a.next_seq.max(h.seq.saturating_add(1));
        if h.is_last() {
            a.finished = true;
            a.batches_sent = h.seq;
            a.next_seq = h.seq;
        } else {
            a.batches_received += 1;
            a.transitions_received += u64::from(h.count);
            a.batch_size = u64::from(h.count);
            a.batches_sent = a.batches_sent.max(h.seq.saturating_add(1));
        }
        a.env_steps = a.env_steps.max(h.env_steps);
        a.last_policy_version = a.last_policy_version.max(h.policy_version);
        if a.first_ns == 0 {
            a.first_ns = h.send_time_ns;
        }
        a.last_ns = h.send_time_ns;
    }

    /// The incarnations that may still send, as (slot, batches received or skipped).
    pub fn live(&self) -> impl Iterator<Item = (usize, u64)> + '_ {
        self.actors
            .iter()
            .filter(|a| !a.finished && a.crashed.is_none())
            .map(|a| (a.index as usize, a.next_seq))
    }

    /// The totals and distributions.
    pub fn metrics(&self) -> PipelineMetrics {
        let mut actors = self.actors.clone();
        for a in &mut actors {
            let secs = (a.last_ns.saturating_sub(a.first_ns)) as f64 / 1e9;
            a.env_steps_per_second = if secs > 0.0 {
                a.env_steps as f64 / secs
            } else {
                0.0
            };
        }
        PipelineMetrics {
            transitions_sent: actors.iter().map(|a| a.batches_sent * a.batch_size).sum(),
            transitions_received: actors.iter().map(|a| a.transitions_received).sum(),
            transitions_dropped: actors
                .iter()
                .map(|a| a.batches_dropped * a.batch_size)
                .sum(),
            transitions_rejected: actors
                .iter()
                .map(|a| a.transitions_rejected_by_actor + a.transitions_rejected_by_learner)
                .sum(),
            batches_bad_layout: self.bad_layout,
            batches_bad_header: self.bad_header,
            actor_restarts: self.restarts,
            actors,
            batch_transit_us: self.transit.percentiles(),
            weight_staleness_us: self.staleness.percentiles(),
            policy_lag: self.lag.percentiles(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(actor: u32, seq: u64, last: u32) -> BatchHeader {
        BatchHeader {
            layout: LAYOUT_VERSION,
            actor,
            seq,
            last,
            count: if last == 0 { 8 } else { 0 },
            send_time_ns: 1_000 + seq,
            policy_version: 1,
            ..BatchHeader::default()
        }
    }

    #[test]
    fn gaps_are_counted_as_drops_and_sent_equals_received_plus_dropped() {
        let mut ledger = Ledger::new(2, 0, 4);
        for seq in [0, 1, 3, 4] {
            ledger.record(&header(0, seq, 0), 5_000, 3);
        }
        ledger.record(&header(0, 6, 1), 5_000, 3); // last message: 6 batches sent
        for seq in 0..3 {
            ledger.record(&header(1, seq, 0), 5_000, 3);
        }
        let m = ledger.metrics();
        let a = &m.actors[0];
        assert_eq!(
            (a.batches_sent, a.batches_received, a.batches_dropped),
            (6, 4, 2)
        );
        assert!(a.finished);
        assert_eq!(m.actors[1].batches_dropped, 0);
        assert_eq!(m.transitions_sent, 6 * 8 + 3 * 8);
        assert_eq!(
            m.transitions_sent,
            m.transitions_received + m.transitions_dropped
        );
        assert_eq!(m.policy_lag.p50, 2.0);
    }

    #[test]
    fn a_respawn_is_accounted_apart() {
        let mut ledger = Ledger::new(2, 0, 4);
        for seq in 0..3 {
            ledger.record(&header(0, seq, 0), 5_000, 1);
        }
        ledger.crashed(0, 0, "killed by signal 9".into());
        assert_eq!(ledger.live().collect::<Vec<_>>(), vec![(1, 0)]);
        ledger.respawned(0, 7);
        let mut h = header(0, 0, 0);
        h.generation = 7;
        ledger.record(&h, 5_000, 1);
        let m = ledger.metrics();
        assert_eq!(m.actor_restarts, 1);
        let old = m.actors.iter().find(|a| a.index == 0 && a.generation == 0);
        let new = m.actors.iter().find(|a| a.index == 0 && a.generation == 7);
        let (old, new) = (old.expect("old"), new.expect("new"));
        assert_eq!((old.batches_received, old.batches_dropped), (3, 0));
        assert_eq!(old.crashed.as_deref(), Some("killed by signal 9"));
        assert_eq!((new.batches_received, new.batches_dropped), (1, 0));
    }

    #[test]
    fn another_layout_is_refused_and_counted() {
        let mut ledger = Ledger::new(1, 0, 3);
        let mut h = header(0, 0, 0);
        assert_eq!(ledger.admit(&h, 8), Admission::Accepted);
        h.layout += 1;
        assert_eq!(ledger.admit(&h, 8), Admission::BadLayout);
        assert_eq!(ledger.metrics().batches_bad_layout, 1);
    }

    #[test]
    fn a_header_that_does_not_hold_is_counted_and_dropped_never_used() {
        let mut ledger = Ledger::new(1, 0, 3);
        for (actor, count, payload, last) in [
            (3, 8, 8, 0),        // beyond this run's 3 slots
            (64, 8, 8, 0),       // beyond any run's slots
            (u32::MAX, 8, 8, 0), // would index out of every array
            (0, 9, 8, 0),        // count is not the payload's length
            (0, 8, 8, 1),        // a last message with transitions
        ] {
            let mut h = header(actor, 0, last);
            h.count = count;
            assert_eq!(ledger.admit(&h, payload), Admission::BadHeader, "{h:?}");
        }
        let m = ledger.metrics();
        assert_eq!(m.batches_bad_header, 5);
        assert_eq!(m.actors.len(), 1, "no stats were made for a refused header");
        assert_eq!(m.transitions_received, 0);
    }
}
