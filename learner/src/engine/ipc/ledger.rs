//! Per-actor accounting of everything that crosses the transport: every header is
//! checked before it is used, and nothing is lost without being counted.

use super::roundtrip::{GrantClock, PublishClock};
use crate::engine::nstep::NStep;
use crate::metrics::{Counts, Latency, Percentiles};
use dqn_rollout::Episode;
use dqn_wire::remote::RemoteRefusals;
use dqn_wire::{BatchHeader, Kind, LAYOUT_VERSION, MAX_LANES, RecordLayout};

/// Which transport carried an actor's messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// Shared memory on the learner's host.
    #[default]
    Iceoryx2,
    /// Zenoh over TCP, from another host.
    Zenoh,
}

impl Transport {
    /// Both, in the order metrics list them.
    pub const ALL: [Self; 2] = [Self::Iceoryx2, Self::Zenoh];

    /// Its name in metrics and summaries.
    pub fn name(self) -> &'static str {
        match self {
            Self::Iceoryx2 => "iceoryx2",
            Self::Zenoh => "zenoh",
        }
    }
}

/// What one actor process (one incarnation of an actor slot) sent and what arrived.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActorStats {
    /// Actor index (its slot).
    pub index: u32,
    /// Incarnation: a number the learner gives each claim of a slot.
    pub generation: u32,
    /// The claimant's node id, in hex (its iceoryx2 node's, or its Zenoh session's).
    pub node: String,
    /// The transport its messages came by.
    #[serde(default)]
    pub transport: Transport,
    /// Batches the actor reports it sent (from its last message; else the highest seen
    /// sequence number + 1).
    pub batches_sent: u64,
    /// Batches received.
    pub batches_received: u64,
    /// Batches missing from the sequence.
    pub batches_dropped: u64,
    /// Transitions received (= stored + pending + rejected by the learner + discarded).
    pub transitions_received: u64,
    /// Transitions stored in replay (with n-step returns: received steps whose n-step
    /// sum was stored).
    pub transitions_stored: u64,
    /// Received steps still waiting in n-step windows for the steps after them, which
    /// never came if the incarnation has ended: counted, not in replay (always 0 with
    /// one-step returns).
    #[serde(default)]
    pub transitions_pending: u64,
    /// Transitions that arrived after the run's budget was spent, discarded.
    pub transitions_discarded: u64,
    /// The actor's env steps, from its latest header.
    pub env_steps: u64,
    /// Env steps per second between its first and latest batch.
    pub env_steps_per_second: f64,
    /// Whether its last message arrived.
    pub finished: bool,
    /// How the process ended, when it died (or was declared stalled or lost) before being
    /// told to stop.
    pub crashed: Option<String>,
    /// It held credit and delivered nothing for the stall timeout.
    pub stalled: bool,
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
    first_env_steps: Option<u64>,
    #[serde(default)]
    batch_size: u64,
    /// The running episode of each env lane.
    #[serde(skip)]
    pub(crate) running: Vec<Lane>,
}

/// One env lane of an actor incarnation: its running episode and n-step window.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Lane {
    /// The running episode so far.
    pub(crate) episode: Episode,
    /// Its steps waiting for their n-step sums.
    pub(crate) window: NStep,
}

impl Lane {
    /// A lane before its first step, summing `n_step` rewards discounted by `gamma`
    /// over records of `layout`.
    pub(crate) fn new(n_step: u64, gamma: f32, layout: RecordLayout) -> Self {
        Self {
            episode: Episode::default(),
            window: NStep::new(n_step, gamma, layout),
        }
    }
}

impl ActorStats {
    /// Env steps per second between its first and latest batch (None before two).
    fn steps_per_second(&self) -> Option<f64> {
        let secs = self.last_ns.saturating_sub(self.first_ns) as f64 / 1e9;
        let steps = self
            .env_steps
            .saturating_sub(self.first_env_steps.unwrap_or(0));
        (secs > 0.0).then(|| steps as f64 / secs)
    }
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
    /// Received transitions the learner refused as invalid (non-finite values, bad
    /// action): counted, never stored. With stored and discarded, they make up every
    /// received transition.
    pub transitions_rejected: u64,
    /// Transitions the actors refused as non-finite before sending (never received):
    /// reported in their headers.
    pub transitions_rejected_by_actors: u64,
    /// Transitions stored in replay.
    pub transitions_stored: u64,
    /// Received steps whose n-step sums never completed (their incarnation ended, or the
    /// run did, before the steps after them came): counted, not stored. With stored,
    /// rejected and discarded, they make up every received transition.
    pub transitions_pending: u64,
    /// Transitions that arrived after the budget was spent: counted, not stored.
    pub transitions_discarded: u64,
    /// Batches refused for another message layout.
    pub batches_bad_layout: u64,
    /// Batches refused for a header that does not hold (an unknown kind, an actor index
    /// beyond the run's slots, a count that is not the payload's length or not a multiple
    /// of its env lanes).
    pub batches_bad_header: u64,
    /// Messages from an actor that does not own the slot it names (never claimed it, or
    /// lost it): counted and dropped.
    pub batches_unclaimed: u64,
    /// Claims refused (the slot taken, another batch size or network).
    pub claims_refused: u64,
    /// Actors declared stalled (credit held, nothing delivered for the stall timeout).
    pub actors_stalled: u64,
    /// Actor processes respawned after dying mid-run.
    pub actor_restarts: u64,
    /// Weights broadcasts.
    pub weights_published: u64,
    /// Credit messages (grants, claims answered, the stop order).
    pub credits_published: u64,
    /// Times the learner found nothing to do and slept on the data event.
    pub learner_idle_waits: u64,
    /// Credits granted because a training-bound learner had waited 1 ms with nothing to
    /// train (to an owner holding none, so that no slow owner idles the learner).
    pub starved_grants: u64,
    /// Context switches of the learner process during the run (voluntary and not).
    pub learner_context_switches: u64,
    /// Remote messages dropped because the learner's queue was full (a peer sending past
    /// its credit); their batches also show as dropped in the sender's sequence.
    pub batches_overflowed: u64,
    /// Batches of a remote owner beyond the credit it was granted: dropped, never stored
    /// (a well-behaved actor never sends one).
    pub batches_over_credit: u64,
    /// Data batches whose sequence number their sender had already sent (a message
    /// captured and sent again): dropped, never stored twice.
    pub batches_replayed: u64,
    /// What the learner's Zenoh session refused from remote peers before anything in it
    /// was used (with --listen; this process's counts, not kept across a resume).
    pub remote_refused: Option<RemoteRefusals>,
    /// Per actor.
    pub actors: Vec<ActorStats>,
    /// Per transport that carried any actor: its actors' totals and round trips.
    pub transports: Vec<TransportMetrics>,
    /// Actor send -> learner receive, in microseconds (actors on this host only: another
    /// host's clock is not comparable).
    pub batch_transit_us: Percentiles,
    /// Learner publish -> applied by an actor, in microseconds (actors on this host only).
    pub weight_staleness_us: Percentiles,
    /// Learner weights version minus the version a batch was acted with.
    pub policy_lag: Percentiles,
}

/// What one transport carried, and its round trips on the learner's clock.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TransportMetrics {
    /// `iceoryx2` or `zenoh`.
    pub transport: Transport,
    /// Actor incarnations that used it.
    pub actors: u64,
    /// Transitions received over it.
    pub transitions_received: u64,
    /// Sum of its actors' env steps per second.
    pub env_steps_per_second: f64,
    /// Grant published -> the batch it allowed received, in microseconds (includes the
    /// actor's stepping of the batch).
    pub credit_round_trip_us: Percentiles,
    /// Weights version published -> the first batch acted with it received, in
    /// microseconds.
    pub weights_round_trip_us: Percentiles,
}

/// The round trips of one transport.
#[derive(Debug, Default)]
struct RoundTrips {
    credit: Latency,
    weights: Latency,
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

/// The counts a checkpoint keeps, so that a resumed run's metrics count the whole run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LedgerState {
    /// Every incarnation so far.
    pub actors: Vec<ActorStats>,
    /// Batches of another layout.
    pub bad_layout: u64,
    /// Batches with a bad header.
    pub bad_header: u64,
    /// Messages from non-owners.
    pub unclaimed: u64,
    /// Claims refused.
    pub claims_refused: u64,
    /// Actors respawned.
    pub restarts: u64,
}

/// What the learner did for its actors, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Work {
    /// Weights broadcasts.
    pub weights_published: u64,
    /// Credit messages.
    pub credits_published: u64,
    /// Idle waits on the data event.
    pub idle_waits: u64,
    /// Credits granted to a starved learner.
    pub starved_grants: u64,
    /// Context switches of the learner process.
    pub context_switches: u64,
}

/// Accounting for all actors of a run.
#[derive(Debug)]
pub struct Ledger {
    /// Every incarnation seen, in order of appearance.
    actors: Vec<ActorStats>,
    slots: usize,
    bad_layout: u64,
    bad_header: u64,
    unclaimed: u64,
    claims_refused: u64,
    restarts: u64,
    /// The position in `actors` of each slot's current owner.
    current: Vec<Option<usize>>,
    /// Counters of the learner's own work.
    pub work: Work,
    /// Send -> receive latency of every data batch.
    transit: Latency,
    /// Publish -> applied latency reported by actors.
    staleness: Latency,
    /// Policy lag of every batch, in versions.
    lag: Counts,
    /// When each slot's batches were granted.
    grants: GrantClock,
    /// When each recent weights version was published.
    publishes: PublishClock,
    /// Round trips per transport, in [`Transport::ALL`] order.
    round_trips: [RoundTrips; 2],
    /// What the Zenoh session refused before the learner saw it (with `listen`).
    pub remote: Option<RemoteRefusals>,
    /// Remote owners' batches beyond their credit.
    over_credit: u64,
    /// Data batches whose sequence number their incarnation had already sent.
    replayed: u64,
}

impl Ledger {
    /// Accounting for a run with `slots` actor slots, continuing the counts of `resumed`
    /// (its incarnations that were still running ended with their learner).
    pub fn new(slots: usize, resumed: Option<LedgerState>) -> Self {
        let r = resumed.unwrap_or_default();
        let mut actors = r.actors;
        for a in &mut actors {
            if !a.finished && a.crashed.is_none() {
                a.crashed = Some("ended with the learner process".into());
            }
        }
        Self {
            actors,
            slots,
            bad_layout: r.bad_layout,
            bad_header: r.bad_header,
            unclaimed: r.unclaimed,
            claims_refused: r.claims_refused,
            restarts: r.restarts,
            current: vec![None; slots],
            work: Work::default(),
            transit: Latency::new(),
            staleness: Latency::new(),
            lag: Counts::new(),
            grants: GrantClock::new(slots),
            publishes: PublishClock::default(),
            round_trips: Default::default(),
            remote: None,
            over_credit: 0,
            replayed: 0,
        }
    }

    /// What a checkpoint keeps.
    pub fn state(&self) -> LedgerState {
        LedgerState {
            actors: self.actors.clone(),
            bad_layout: self.bad_layout,
            bad_header: self.bad_header,
            unclaimed: self.unclaimed,
            claims_refused: self.claims_refused,
            restarts: self.restarts,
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
        let count_ok = h.count as usize == payload_len
            && match h.kind() {
                Some(Kind::Data) => {
                    h.lanes <= MAX_LANES && h.count.is_multiple_of(h.lane_count()) && h.scored <= 1
                }
                Some(Kind::Claim | Kind::Last) => payload_len == 0,
                None => false,
            };
        if !(slot_ok && count_ok) {
            self.bad_header += 1;
            return Admission::BadHeader;
        }
        Admission::Accepted
    }

    /// Counts remote bytes that were no message: another layout, or a length that is not
    /// the header's.
    pub fn malformed(&mut self, e: &dqn_wire::remote::codec::DecodeError) {
        match e {
            dqn_wire::remote::codec::DecodeError::Layout { .. } => self.bad_layout += 1,
            _ => self.bad_header += 1,
        }
    }

    /// Counts a message from an actor that does not own its slot.
    pub fn unclaimed(&mut self) {
        self.unclaimed += 1;
    }

    /// Counts a remote owner's batch beyond its credit (dropped, never stored).
    pub fn over_credit(&mut self) {
        self.over_credit += 1;
    }

    /// True (and counted) for a data batch whose sequence number its incarnation already
    /// sent: a message sent again (a replay captured on the way), never stored twice.
    /// Both transports deliver an actor's batches in order, so an honest one never does.
    pub fn replayed(&mut self, h: &BatchHeader) -> bool {
        let seen = h.seq < self.actor(h.actor, h.generation).next_seq;
        if seen {
            self.replayed += 1;
        }
        seen
    }

    /// Counts a refused claim.
    pub fn claim_refused(&mut self) {
        self.claims_refused += 1;
    }

    /// Registers the accepted claim of slot `index` by `node` over `transport` as
    /// incarnation `generation`.
    pub fn claimed(&mut self, index: u32, generation: u32, node: u128, transport: Transport) {
        let a = self.actor(index, generation);
        a.node = format!("{node:x}");
        a.transport = transport;
        self.grants.reset(index as usize);
        let pos = self
            .actors
            .iter()
            .rposition(|a| a.index == index && a.generation == generation);
        if let Some(slot) = self.current.get_mut(index as usize) {
            *slot = pos;
        }
    }

    /// The stats of incarnation `generation` of actor `index`, added on first sight (an
    /// actor that joined by hand, or a respawn).
    pub fn actor(&mut self, index: u32, generation: u32) -> &mut ActorStats {
        // The slot's current owner, found at once; other incarnations by search.
        if let Some(Some(p)) = self.current.get(index as usize)
            && self.actors[*p].generation == generation
        {
            return &mut self.actors[*p];
        }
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

    /// Marks incarnation `generation` of actor `index` as dead (`how` it ended), unless
    /// it already finished or was declared dead.
    pub fn crashed(&mut self, index: u32, generation: u32, how: String) {
        let a = self.actor(index, generation);
        if !a.finished && a.crashed.is_none() {
            a.crashed = Some(how);
        }
    }

    /// Marks incarnation `generation` of actor `index` as stalled.
    pub fn stalled(&mut self, index: u32, generation: u32, how: String) {
        let a = self.actor(index, generation);
        a.stalled = true;
        a.crashed = Some(how);
    }

    /// Marks every incarnation that neither sent its last message nor was found dead as
    /// having ended without one, at the end of a run: metrics.json says how every
    /// incarnation ended (a remote actor behind a cut link is one).
    pub fn end_unfinished(&mut self) {
        for a in &mut self.actors {
            if !a.finished && a.crashed.is_none() {
                a.crashed = Some(
                    "sent no last message before the learner stopped (still running, hung, or its link cut)"
                        .into(),
                );
            }
        }
    }

    /// Batches incarnation `generation` of actor `index` has used of its credit: received,
    /// or missing from its sequence.
    pub fn used(&mut self, index: u32, generation: u32) -> u64 {
        self.actor(index, generation).next_seq
    }

    /// Notes that `slot` may have sent `granted` batches in all, as published at `now_ns`.
    pub fn granted(&mut self, slot: usize, granted: u64, now_ns: u64) {
        self.grants.granted(slot, granted, now_ns);
    }

    /// Notes that weights `version` were published at `now_ns`.
    pub fn weights_published(&mut self, version: u64, now_ns: u64) {
        self.publishes.published(version, now_ns);
    }

    /// Counts the respawn of a dead actor.
    pub fn respawned(&mut self) {
        self.restarts += 1;
    }

    /// Records one admitted header that came over `transport` at `now_ns` while weights
    /// `version` are current. The latencies are those of data batches: an actor's last
    /// message is sent when it is told to stop, so its transit measures the shutdown, not
    /// the pipeline. Transit and staleness compare the actor's clock with the learner's,
    /// so they are kept for actors on this host only; the round trips, for all.
    pub fn record(&mut self, h: &BatchHeader, now_ns: u64, version: u64, transport: Transport) {
        if !h.is_last() {
            if transport == Transport::Iceoryx2 {
                self.transit
                    .record_nanos(now_ns.saturating_sub(h.send_time_ns));
                if h.weight_staleness_ns > 0 {
                    self.staleness.record_nanos(h.weight_staleness_ns);
                }
            }
            self.lag.record(version.saturating_sub(h.policy_version));
            self.record_round_trips(h, now_ns, transport);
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
        if !h.is_last() && a.first_env_steps.is_none() {
            a.first_env_steps = Some(h.env_steps.saturating_sub(u64::from(h.count)));
        }
        a.env_steps = a.env_steps.max(h.env_steps);
        a.last_policy_version = a.last_policy_version.max(h.policy_version);
        if a.first_ns == 0 {
            a.first_ns = h.send_time_ns;
        }
        a.last_ns = h.send_time_ns;
    }

    /// The credit round trip of data batch `h`, and its weights round trip when it is the
    /// first its actor acted with its weights version.
    fn record_round_trips(&mut self, h: &BatchHeader, now_ns: u64, transport: Transport) {
        let rt = &mut self.round_trips[transport as usize];
        if h.kind() == Some(Kind::Data)
            && let Some(ns) = self.grants.received(h.actor as usize, h.seq, now_ns)
        {
            rt.credit.record_nanos(ns);
        }
        let newer = {
            let a = self.actor(h.actor, h.generation);
            h.policy_version > a.last_policy_version
        };
        if newer && let Some(at) = self.publishes.sent_at(h.policy_version) {
            self.round_trips[transport as usize]
                .weights
                .record_nanos(now_ns.saturating_sub(at));
        }
    }

    /// The transport's figures for TensorBoard: transit, weight staleness and policy lag
    /// (p50 and p99 since the start), and each current actor's env steps per second
    /// since its first batch.
    pub fn live_scalars(&self) -> Vec<(String, f64)> {
        let mut out = Vec::with_capacity(6 + self.slots);
        for (name, p) in [
            ("batch_transit_us", self.transit.percentiles()),
            ("weight_staleness_us", self.staleness.percentiles()),
            ("policy_lag", self.lag.percentiles()),
        ] {
            if p.count > 0 {
                out.push((format!("ipc/{name}_p50"), p.p50));
                out.push((format!("ipc/{name}_p99"), p.p99));
            }
        }
        for a in self.current.iter().flatten().map(|&i| &self.actors[i]) {
            if let Some(rate) = a.steps_per_second() {
                out.push((format!("actors/{}/env_steps_per_s", a.index), rate));
            }
        }
        out
    }

    /// The totals and distributions.
    pub fn metrics(&self) -> PipelineMetrics {
        let mut actors = self.actors.clone();
        for a in &mut actors {
            if let Some(rate) = a.steps_per_second() {
                a.env_steps_per_second = rate;
            }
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
                .map(|a| a.transitions_rejected_by_learner)
                .sum(),
            transitions_rejected_by_actors: actors
                .iter()
                .map(|a| a.transitions_rejected_by_actor)
                .sum(),
            transitions_stored: actors.iter().map(|a| a.transitions_stored).sum(),
            transitions_pending: actors.iter().map(|a| a.transitions_pending).sum(),
            transitions_discarded: actors.iter().map(|a| a.transitions_discarded).sum(),
            batches_bad_layout: self.bad_layout,
            batches_bad_header: self.bad_header,
            batches_unclaimed: self.unclaimed,
            claims_refused: self.claims_refused,
            actors_stalled: actors.iter().filter(|a| a.stalled).count() as u64,
            actor_restarts: self.restarts,
            weights_published: self.work.weights_published,
            credits_published: self.work.credits_published,
            learner_idle_waits: self.work.idle_waits,
            starved_grants: self.work.starved_grants,
            learner_context_switches: self.work.context_switches,
            batches_overflowed: self.remote.as_ref().map_or(0, |r| r.overflowed),
            batches_over_credit: self.over_credit,
            batches_replayed: self.replayed,
            remote_refused: self.remote.clone(),
            transports: self.transports(&actors),
            actors,
            batch_transit_us: self.transit.percentiles(),
            weight_staleness_us: self.staleness.percentiles(),
            policy_lag: self.lag.percentiles(),
        }
    }
}

impl Ledger {
    /// The figures of each transport that carried any actor.
    fn transports(&self, actors: &[ActorStats]) -> Vec<TransportMetrics> {
        Transport::ALL
            .iter()
            .filter_map(|&t| {
                let of: Vec<&ActorStats> = actors.iter().filter(|a| a.transport == t).collect();
                let rt = &self.round_trips[t as usize];
                (!of.is_empty()).then(|| TransportMetrics {
                    transport: t,
                    actors: of.len() as u64,
                    transitions_received: of.iter().map(|a| a.transitions_received).sum(),
                    env_steps_per_second: of.iter().map(|a| a.env_steps_per_second).sum(),
                    credit_round_trip_us: rt.credit.percentiles(),
                    weights_round_trip_us: rt.weights.percentiles(),
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(actor: u32, seq: u64, last: u32) -> BatchHeader {
        BatchHeader {
            layout: LAYOUT_VERSION,
            kind: if last == 0 { Kind::Data } else { Kind::Last } as u32,
            actor,
            seq,
            count: if last == 0 { 8 } else { 0 },
            send_time_ns: 1_000 + seq,
            policy_version: 1,
            ..BatchHeader::default()
        }
    }

    #[test]
    fn gaps_are_counted_as_drops_and_sent_equals_received_plus_dropped() {
        let mut ledger = Ledger::new(4, None);
        for seq in [0, 1, 3, 4] {
            ledger.record(&header(0, seq, 0), 5_000, 3, Transport::Iceoryx2);
        }
        ledger.record(&header(0, 6, 1), 5_000, 3, Transport::Iceoryx2); // last message: 6 batches sent
        for seq in 0..3 {
            ledger.record(&header(1, seq, 0), 5_000, 3, Transport::Iceoryx2);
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
    fn actor_refusals_are_counted_apart_so_received_is_stored_rejected_and_discarded() {
        let mut ledger = Ledger::new(2, None);
        let mut h = header(0, 0, 0);
        h.rejected = 5;
        ledger.record(&h, 5_000, 1, Transport::Iceoryx2);
        let a = ledger.actor(0, 0);
        a.transitions_stored = 6;
        a.transitions_rejected_by_learner = 1;
        a.transitions_discarded = 1;
        let m = ledger.metrics();
        assert_eq!(m.transitions_received, 8);
        assert_eq!(m.transitions_rejected, 1);
        assert_eq!(m.transitions_rejected_by_actors, 5);
        assert_eq!(
            m.transitions_received,
            m.transitions_stored + m.transitions_rejected + m.transitions_discarded
        );
    }

    #[test]
    fn an_incarnation_without_a_last_message_says_how_it_ended() {
        let mut ledger = Ledger::new(2, None);
        ledger.record(&header(0, 0, 0), 5_000, 1, Transport::Zenoh);
        ledger.record(&header(1, 0, 0), 5_000, 1, Transport::Iceoryx2);
        ledger.record(&header(1, 1, 1), 5_000, 1, Transport::Iceoryx2);
        ledger.end_unfinished();
        let m = ledger.metrics();
        assert!(
            m.actors[0]
                .crashed
                .as_deref()
                .is_some_and(|c| c.contains("no last message"))
        );
        assert!(m.actors[1].finished);
        assert_eq!(m.actors[1].crashed, None);
    }

    #[test]
    fn a_respawn_is_accounted_apart() {
        let mut ledger = Ledger::new(4, None);
        for seq in 0..3 {
            ledger.record(&header(0, seq, 0), 5_000, 1, Transport::Iceoryx2);
        }
        ledger.record(&header(1, 0, 0), 5_000, 1, Transport::Iceoryx2);
        ledger.crashed(0, 0, "killed by signal 9".into());
        assert_eq!(ledger.used(0, 0), 3);
        ledger.respawned();
        let mut h = header(0, 0, 0);
        h.generation = 7;
        ledger.record(&h, 5_000, 1, Transport::Iceoryx2);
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
    fn a_resumed_ledger_continues_the_counts() {
        let mut ledger = Ledger::new(4, None);
        for seq in 0..3 {
            ledger.record(&header(0, seq, 0), 5_000, 1, Transport::Iceoryx2);
        }
        ledger.unclaimed();
        let resumed = Ledger::new(4, Some(ledger.state()));
        let m = resumed.metrics();
        assert_eq!(m.transitions_received, 24);
        assert_eq!(m.batches_unclaimed, 1);
        assert_eq!(
            m.actors[0].crashed.as_deref(),
            Some("ended with the learner process")
        );
    }

    #[test]
    fn another_layout_is_refused_and_counted() {
        let mut ledger = Ledger::new(3, None);
        let mut h = header(0, 0, 0);
        assert_eq!(ledger.admit(&h, 8), Admission::Accepted);
        h.layout += 1;
        assert_eq!(ledger.admit(&h, 8), Admission::BadLayout);
        assert_eq!(ledger.metrics().batches_bad_layout, 1);
    }

    #[test]
    fn a_header_that_does_not_hold_is_counted_and_dropped_never_used() {
        let mut ledger = Ledger::new(3, None);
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
        let mut h = header(0, 0, 0);
        h.kind = 9;
        assert_eq!(ledger.admit(&h, 8), Admission::BadHeader, "unknown kind");
        for lanes in [3, MAX_LANES + 1, u32::MAX] {
            let mut h = header(0, 0, 0);
            h.lanes = lanes;
            assert_eq!(ledger.admit(&h, 8), Admission::BadHeader, "{lanes} lanes");
        }
        for lanes in [0, 1, 2, 4, 8] {
            let mut h = header(0, 0, 0);
            h.lanes = lanes;
            assert_eq!(ledger.admit(&h, 8), Admission::Accepted, "{lanes} lanes");
        }
        for (scored, admitted) in [(0, true), (1, true), (2, false), (u32::MAX, false)] {
            let mut h = header(0, 0, 0);
            h.scored = scored;
            assert_eq!(
                ledger.admit(&h, 8) == Admission::Accepted,
                admitted,
                "scored = {scored}"
            );
        }
        let m = ledger.metrics();
        assert_eq!(m.batches_bad_header, 11);
        assert!(
            m.actors.is_empty(),
            "no stats were made for a refused header"
        );
        assert_eq!(m.transitions_received, 0);
    }

    #[test]
    fn remote_clocks_are_not_compared_and_round_trips_are_kept_per_transport() {
        let mut ledger = Ledger::new(4, None);
        ledger.claimed(0, 0, 11, Transport::Iceoryx2);
        ledger.claimed(1, 0, 22, Transport::Zenoh);
        ledger.granted(0, 1, 1_000);
        ledger.granted(1, 1, 1_000);
        ledger.weights_published(1, 2_000);
        let mut remote = header(1, 0, 0);
        // Another host's clock: far ahead of the learner's.
        remote.send_time_ns = u64::MAX / 2;
        remote.weight_staleness_ns = 123_456_789;
        ledger.record(&header(0, 0, 0), 9_000, 1, Transport::Iceoryx2);
        ledger.record(&remote, 11_000, 1, Transport::Zenoh);
        let m = ledger.metrics();
        assert_eq!(m.batch_transit_us.count, 1, "only the local batch is timed");
        assert_eq!(m.weight_staleness_us.count, 0);
        let of = |t: Transport| {
            m.transports
                .iter()
                .find(|x| x.transport == t)
                .expect("both transports")
        };
        let (local, zenoh) = (of(Transport::Iceoryx2), of(Transport::Zenoh));
        assert_eq!((local.actors, zenoh.actors), (1, 1));
        assert_eq!(local.credit_round_trip_us.count, 1);
        assert_eq!(zenoh.credit_round_trip_us.count, 1);
        assert!(
            (zenoh.credit_round_trip_us.p50 - 10.0).abs() < 0.1,
            "{:?}",
            zenoh
        );
        assert!(
            (zenoh.weights_round_trip_us.p50 - 9.0).abs() < 0.1,
            "{:?}",
            zenoh
        );
        assert_eq!(m.actors[1].transport, Transport::Zenoh);
    }
}
