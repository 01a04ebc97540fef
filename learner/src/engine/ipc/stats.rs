//! Per-actor accounting of everything that crosses the transport: nothing is lost
//! without being counted.

use crate::metrics::{Counts, Latency, Percentiles};
use dqn_common::messages::{BatchHeader, MAX_ACTORS};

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

/// Accounting for all actors of a run.
#[derive(Debug)]
pub struct Ingest {
    /// Every incarnation seen, in order of appearance.
    actors: Vec<ActorStats>,
    bad_layout: u64,
    restarts: u64,
    /// Batches each actor may have sent in total (flow-control credits).
    granted: [u64; MAX_ACTORS],
    /// Send -> receive latency of every batch.
    pub transit: Latency,
    /// Publish -> applied latency reported by actors.
    pub staleness: Latency,
    /// Policy lag of every batch, in versions.
    pub lag: Counts,
}

impl Ingest {
    /// Accounting for `actors` spawned actors of incarnation `generation`; every actor
    /// slot, including those of actors that may join by hand, starts with `window` credits.
    pub fn new(actors: usize, window: u64, generation: u32) -> Self {
        Self {
            actors: (0..actors as u32)
                .map(|index| ActorStats {
                    index,
                    generation,
                    ..ActorStats::default()
                })
                .collect(),
            bad_layout: 0,
            restarts: 0,
            granted: [window; MAX_ACTORS],
            transit: Latency::new(),
            staleness: Latency::new(),
            lag: Counts::new(),
        }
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

    /// Marks incarnation `generation` of actor `index` as dead (`how` it ended): it is
    /// granted nothing more.
    pub fn crashed(&mut self, index: u32, generation: u32, how: String) {
        self.actor(index, generation).crashed = Some(how);
    }

    /// Registers the respawn of actor `index` as `generation`, which starts its sequence
    /// at 0 with `window` credits.
    pub fn respawned(&mut self, index: u32, generation: u32, window: u64) {
        self.restarts += 1;
        self.actor(index, generation);
        self.granted[index as usize] = window;
    }

    /// Checks one received header's layout, counting it if refused.
    pub fn accept_layout(&mut self, h: &BatchHeader) -> bool {
        let ok = h.layout == dqn_common::messages::LAYOUT_VERSION;
        if !ok {
            self.bad_layout += 1;
        }
        ok
    }

    /// Records one received header at `now_ns` while weights `version` are current.
    pub fn record(&mut self, h: &BatchHeader, now_ns: u64, version: u64) {
        self.transit
            .record_nanos(now_ns.saturating_sub(h.send_time_ns));
        if h.weight_staleness_ns > 0 {
            self.staleness.record_nanos(h.weight_staleness_ns);
        }
        if h.last == 0 {
            self.lag.record(version.saturating_sub(h.policy_version));
        }
        let a = self.actor(h.actor, h.generation);
        a.transitions_rejected_by_actor = a.transitions_rejected_by_actor.max(h.rejected);
        if h.seq > a.next_seq {
            a.batches_dropped += h.seq - a.next_seq;
        }
        a.next_seq = a.next_seq.max(h.seq + 1);
        if h.last != 0 {
            a.finished = true;
            a.batches_sent = h.seq;
            a.next_seq = h.seq;
        } else {
            a.batches_received += 1;
            a.transitions_received += u64::from(h.count);
            a.batch_size = u64::from(h.count);
            a.batches_sent = a.batches_sent.max(h.seq + 1);
        }
        a.env_steps = a.env_steps.max(h.env_steps);
        a.last_policy_version = a.last_policy_version.max(h.policy_version);
        if a.first_ns == 0 {
            a.first_ns = h.send_time_ns;
        }
        a.last_ns = h.send_time_ns;
    }

    /// Incarnations that may still send.
    fn live(&self) -> impl Iterator<Item = &ActorStats> {
        self.actors
            .iter()
            .filter(|a| !a.finished && a.crashed.is_none())
    }

    /// Batches granted to live actors and not yet received.
    fn outstanding(&self) -> u64 {
        self.live()
            .map(|a| self.granted[a.index as usize].saturating_sub(a.next_seq))
            .sum()
    }

    /// Grants batches, one at a time to the actor with the fewest grants, until `want`
    /// are outstanding. Returns true when anything was granted.
    pub fn top_up(&mut self, want: u64) -> bool {
        let mut changed = false;
        let mut outstanding = self.outstanding();
        while outstanding < want {
            let Some(a) = self.live().min_by_key(|a| self.granted[a.index as usize]) else {
                break;
            };
            let i = a.index as usize;
            self.granted[i] = self.granted[i].max(a.next_seq) + 1;
            outstanding += 1;
            changed = true;
        }
        changed
    }

    /// The current grants, for [`super::ports::LearnerPorts::grant`].
    pub fn granted(&self) -> &[u64; MAX_ACTORS] {
        &self.granted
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
        let mut ingest = Ingest::new(2, 1, 0);
        for seq in [0, 1, 3, 4] {
            ingest.record(&header(0, seq, 0), 5_000, 3);
        }
        ingest.record(&header(0, 6, 1), 5_000, 3); // last message: 6 batches sent
        for seq in 0..3 {
            ingest.record(&header(1, seq, 0), 5_000, 3);
        }
        let m = ingest.metrics();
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
    fn credits_go_round_robin_up_to_the_wanted_number() {
        let mut ingest = Ingest::new(3, 1, 0);
        // Every actor starts with one credit: three outstanding.
        assert!(!ingest.top_up(3));
        ingest.record(&header(0, 0, 0), 5_000, 1);
        ingest.record(&header(1, 0, 0), 5_000, 1);
        assert!(ingest.top_up(3));
        assert_eq!(&ingest.granted()[..3], &[2, 2, 1]);
        assert!(!ingest.top_up(1), "already one outstanding");
        ingest.record(&header(2, 0, 0), 5_000, 1);
        ingest.record(&header(0, 1, 0), 5_000, 1);
        ingest.record(&header(1, 1, 0), 5_000, 1);
        assert!(
            ingest.top_up(1),
            "nothing outstanding: one batch is granted"
        );
        assert_eq!(
            &ingest.granted()[..3],
            &[2, 2, 2],
            "fewest grants goes first"
        );
        assert!(!ingest.top_up(1));
    }

    #[test]
    fn a_respawn_is_accounted_apart_and_a_dead_actor_gets_no_credit() {
        let mut ingest = Ingest::new(2, 1, 0);
        for seq in 0..3 {
            ingest.record(&header(0, seq, 0), 5_000, 1);
        }
        ingest.record(&header(1, 0, 0), 5_000, 1);
        ingest.crashed(0, 0, "killed by signal 9".into());
        // Only actor 1 is live: its one outstanding credit satisfies the want.
        assert!(ingest.top_up(1));
        assert_eq!(ingest.granted()[0], 1, "the dead actor got nothing");
        ingest.respawned(0, 7, 2);
        assert_eq!(ingest.granted()[0], 2);
        let mut h = header(0, 0, 0);
        h.generation = 7;
        ingest.record(&h, 5_000, 1);
        let m = ingest.metrics();
        assert_eq!(m.actor_restarts, 1);
        let old = m.actors.iter().find(|a| a.index == 0 && a.generation == 0);
        let new = m.actors.iter().find(|a| a.index == 0 && a.generation == 7);
        let (old, new) = (old.expect("old"), new.expect("new"));
        assert_eq!((old.batches_received, old.batches_dropped), (3, 0));
        assert_eq!(old.crashed.as_deref(), Some("killed by signal 9"));
        assert_eq!((new.batches_received, new.batches_dropped), (1, 0));
        assert_eq!(
            m.transitions_sent,
            m.transitions_received + m.transitions_dropped
        );
    }

    #[test]
    fn another_layout_is_refused_and_counted() {
        let mut ingest = Ingest::new(1, 1, 0);
        let mut h = header(0, 0, 0);
        h.layout = dqn_common::messages::LAYOUT_VERSION;
        assert!(ingest.accept_layout(&h));
        h.layout += 1;
        assert!(!ingest.accept_layout(&h));
        assert_eq!(ingest.metrics().batches_bad_layout, 1);
    }
}
