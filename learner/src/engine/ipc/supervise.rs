//! Supervising the actors: spawned ones that exit are reaped and respawned while their
//! slot has restarts left; an owner that holds credit and delivers nothing for the stall
//! timeout is revoked (and, if spawned, killed to be respawned); an owner joined by hand
//! whose iceoryx2 node died or whose Zenoh token went loses its slot. The book of peers
//! decides; the runner kills, spawns, prints and publishes.

use super::launcher::{ActorsError, Exited};
use super::ledger::Transport;
use super::peers::Peers;
use super::slots::Owner;
use super::{LIVENESS_EVERY, REMOTE_GONE_AFTER, Runner};
use crate::engine::error::RunError;
use dqn_rollout::launch::ActorArgs;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How an owner joined by hand over `via` is found gone.
pub(super) fn gone_how(via: Transport) -> &'static str {
    match via {
        Transport::Iceoryx2 => "its process is gone (iceoryx2 node dead)",
        Transport::Zenoh => {
            "its Zenoh liveliness token disappeared (process gone, host down, or link cut past the lease)"
        }
    }
}

/// An owner declared stalled: revoked and freed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Stalled {
    /// Its slot.
    pub slot: usize,
    /// Its incarnation.
    pub generation: u32,
    /// Why, in words.
    pub how: String,
}

/// What follows a spawned actor's exit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum AfterCrash {
    /// Spawn it again: this is restart `restart` of the slot.
    Respawn {
        /// The slot's restarts so far, this one included.
        restart: u32,
    },
    /// Its slot has no restarts left: the run goes on without it.
    GiveUp,
    /// It died of SIGBUS: the shared memory cannot be backed, which a respawn would only
    /// meet again.
    BusError,
}

/// How long an owner may hold credit without delivering.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Patience {
    /// Any owner's stall timeout.
    pub stall: Duration,
    /// The learner's own lease, which it holds every remote owner to: one it waits on
    /// that sends nothing for this long is gone, whatever lease its session asked for.
    pub lease: Duration,
}

impl Peers {
    /// Declares stalled every owner that has held credit for its limit at `now` without
    /// delivering (starting the clock of those that just began to wait).
    pub fn stalls(&mut self, now: Instant, patience: Patience) -> Vec<Stalled> {
        let owned: Vec<(usize, Owner)> = self.slots.owned().collect();
        let mut stalled = Vec::new();
        for (slot, o) in owned {
            let used = self.ledger.used(slot as u32, o.generation);
            self.flow.note_used(slot, used);
            if self.flow.outstanding(slot) == 0 {
                if let Some(o) = self.slots.owner_mut(slot) {
                    o.waiting_since = None;
                }
                continue;
            }
            let since = o.waiting_since.unwrap_or(now);
            if let Some(owner) = self.slots.owner_mut(slot) {
                owner.waiting_since = Some(since);
            }
            let remote = self.slots.is_remote(slot);
            let limit = if remote {
                patience.stall.min(patience.lease)
            } else {
                patience.stall
            };
            if now.duration_since(since) < limit {
                continue;
            }
            let how = if remote && limit == patience.lease {
                format!(
                    "past the learner's {:.1} s lease: held credit and sent nothing for that long",
                    limit.as_secs_f64()
                )
            } else {
                format!(
                    "stalled: held credit and delivered nothing for {:.1} s",
                    limit.as_secs_f64()
                )
            };
            self.ledger.stalled(slot as u32, o.generation, how.clone());
            self.flow.release(slot, used);
            self.slots.free(slot);
            stalled.push(Stalled {
                slot,
                generation: o.generation,
                how,
            });
        }
        stalled
    }

    /// Accounts for a spawned actor that exited, its slot having used `restarts` of
    /// `limit` restarts (counted up on a respawn).
    pub fn after_crash(&mut self, g: &Exited, restarts: &mut u32, limit: u32) -> AfterCrash {
        self.lose(g.index, g.generation, &g.how);
        self.slots.unreserve(g.index, g.generation);
        if g.signal == Some(libc::SIGBUS) {
            return AfterCrash::BusError;
        }
        if *restarts >= limit {
            return AfterCrash::GiveUp;
        }
        *restarts += 1;
        self.ledger.respawned();
        AfterCrash::Respawn { restart: *restarts }
    }

    /// Frees the slot of an owner joined by hand that is gone; says so in words.
    pub fn lost(&mut self, slot: usize, generation: u32) -> String {
        let via = self.transport(slot);
        self.lose(slot, generation, gone_how(via));
        format!(
            "actor {slot} (joined by hand over {}) is gone; its slot is free",
            via.name()
        )
    }
}

/// Starts actor processes: their binary, run id, logs, and each slot's restarts.
pub(super) struct Spawner {
    /// The actor binary.
    pub bin: PathBuf,
    /// The run's id.
    pub run_id: String,
    /// The run directory (for the actors' logs).
    pub dir: PathBuf,
    /// Restarts used, per spawned slot.
    pub restarts: Vec<u32>,
}

impl Spawner {
    /// The stderr log of an actor incarnation in the run directory: `actor-<i>.log` for
    /// a slot's first process of this learner, `actor-<i>.gen<g>.log` for a respawn. A
    /// resumed run appends to the logs of the run before (see `launcher::open_log`).
    fn log(&self, index: usize, generation: u32) -> PathBuf {
        let name = if self.restarts.get(index).copied().unwrap_or(0) == 0 {
            format!("actor-{index}.log")
        } else {
            format!("actor-{index}.gen{generation}.log")
        };
        self.dir.join(name)
    }
}

impl Runner<'_> {
    /// Starts an actor in slot `index`, with a generation reserved for it.
    pub(super) fn spawn(&mut self, index: usize) -> Result<(), RunError> {
        let cfg = self.cfg;
        let generation = self.peers.slots.reserve(index);
        let args = ActorArgs {
            run: self.spawner.run_id.clone(),
            index: index as u32,
            generation,
            env: cfg.hyper.env,
            schedule: cfg.ipc.schedule_of(index, cfg.hyper.schedule),
            seed: cfg.hyper.seed,
            batch_size: cfg.ipc.actor_batch,
            hidden: cfg.hyper.hidden.clone(),
            envs: cfg.ipc.envs_per_actor,
            dueling: cfg.hyper.dueling,
            scorer: cfg.hyper.scorer(),
        };
        let log = self.spawner.log(index, generation);
        self.actors.spawn(&self.spawner.bin, &args, &log)?;
        Ok(())
    }

    /// Revokes the stalled owners' credit and frees their slots; a spawned one is killed,
    /// to be respawned on reaping.
    pub(super) fn detect_stalls(&mut self) -> Result<(), RunError> {
        let stalled = self.peers.stalls(Instant::now(), self.patience);
        for s in &stalled {
            if self.actors.has(s.slot, s.generation) {
                self.actors.kill(s.slot, s.generation);
            }
            tracing::warn!("actor {} {}; its credit goes to the others", s.slot, s.how);
        }
        if !stalled.is_empty() {
            self.publish_credits()?;
        }
        Ok(())
    }

    /// Reaps dead actors: takes in every batch they sent, removes their iceoryx2
    /// resources, and respawns them while their slot has restarts left.
    pub(super) fn handle_crashes(&mut self) -> Result<(), RunError> {
        let gone = self.actors.reap();
        if gone.is_empty() {
            return Ok(());
        }
        // Complete batches the dead sent are still queued: keep them, then clean up.
        while self.store_next(None)? {}
        let cleaned = self.link.cleanup_dead_nodes();
        let limit = self.cfg.ipc.actor_restarts;
        for g in gone {
            let restarts = &mut self.spawner.restarts[g.index];
            match self.peers.after_crash(&g, restarts, limit) {
                AfterCrash::BusError => {
                    return Err(ActorsError::BusError { index: g.index }.into());
                }
                AfterCrash::GiveUp => tracing::warn!(
                    "actor {} {}; restart limit {limit} reached, going on without it",
                    g.index,
                    g.how
                ),
                AfterCrash::Respawn { restart } => {
                    self.spawn(g.index)?;
                    tracing::warn!(
                        "actor {} {}; cleaned {cleaned} dead iceoryx2 nodes, respawned it (restart {restart} of {limit})",
                        g.index,
                        g.how
                    );
                }
            }
        }
        self.publish_credits()
    }

    /// The owners joined by hand (local or remote) that are gone: a local one whose
    /// iceoryx2 node died, a remote one whose liveliness token disappeared at least
    /// [`REMOTE_GONE_AFTER`] ago.
    pub(super) fn gone_by_hand(&self) -> Result<Vec<(usize, Owner)>, RunError> {
        let by_hand: Vec<_> = self
            .peers
            .slots
            .owned()
            .filter(|(slot, o)| !self.actors.has(*slot, o.generation))
            .collect();
        let mut alive = None;
        let mut gone = Vec::new();
        for (slot, o) in by_hand {
            let dead = if self.peers.slots.is_remote(slot) {
                self.remote
                    .as_ref()
                    .and_then(|r| r.gone_for(o.node))
                    .is_some_and(|d| d >= REMOTE_GONE_AFTER)
            } else {
                if alive.is_none() {
                    alive = Some(self.link.live_nodes()?);
                }
                alive.as_ref().is_some_and(|a| !a.contains(&o.node))
            };
            if dead {
                gone.push((slot, o));
            }
        }
        Ok(gone)
    }

    /// Frees the slots of owners joined by hand whose iceoryx2 node died or whose Zenoh
    /// liveliness token disappeared (spawned actors are reaped as children), keeping the
    /// complete batches they sent before.
    pub(super) fn detect_lost_owners(&mut self) -> Result<(), RunError> {
        if self.last_liveness.elapsed() < LIVENESS_EVERY {
            return Ok(());
        }
        self.last_liveness = Instant::now();
        let gone = self.gone_by_hand()?;
        let changed = !gone.is_empty();
        for (slot, o) in gone {
            while self.store_next(None)? {}
            let line = self.peers.lost(slot, o.generation);
            tracing::warn!("{line}");
        }
        if changed {
            self.link.cleanup_dead_nodes();
            self.publish_credits()?;
        }
        Ok(())
    }

    /// After the stop order, takes in what the owners still send (actors joined by hand
    /// are no children to wait for) until each has sent its last message or its node is
    /// dead, or `timeout` passes: their last batches are counted, not lost unseen.
    pub(super) fn await_joined_by_hand(&mut self, timeout: Duration) {
        let start = Instant::now();
        let mut looked = start;
        while start.elapsed() < timeout && self.peers.slots.owned().next().is_some() {
            // The stop order again, for a remote actor whose copy was dropped.
            let _ = self.refresh_remote_credits();
            if self.link.wait_for_data(Duration::from_millis(2)).is_err() {
                break;
            }
            // Everything queued first: an actor sends its last message and then exits, so
            // its token may vanish while that message still waits in the queue.
            self.drain();
            if looked.elapsed() >= LIVENESS_EVERY {
                looked = Instant::now();
                if let Ok(gone) = self.gone_by_hand() {
                    self.drain();
                    for (slot, _) in gone {
                        self.peers.slots.free(slot);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::inbox::Verdict;
    use super::super::peers::fixture::{BATCH, claim, data, peers};
    use super::*;

    const PATIENCE: Patience = Patience {
        stall: Duration::from_secs(4),
        lease: Duration::from_secs(1),
    };

    /// A book whose slot `slot` is owned by `node` over `via`, with one batch of credit.
    fn owned(slot: u32, node: u128, via: Transport) -> (Peers, u32) {
        let mut p = peers();
        assert_eq!(
            p.take(&claim(slot, node), 0, via, 0, &mut |_| true),
            Verdict::Claimed
        );
        p.flow.top_up(1, 1);
        let g = p.slots.owner(slot as usize).expect("owned").generation;
        (p, g)
    }

    #[test]
    fn an_owner_holding_credit_that_delivers_nothing_is_stalled_at_its_timeout() {
        let (mut p, g) = owned(0, 5, Transport::Iceoryx2);
        let t0 = Instant::now();
        assert_eq!(p.stalls(t0, PATIENCE), vec![], "its clock starts");
        assert_eq!(p.stalls(t0 + PATIENCE.stall / 2, PATIENCE), vec![]);
        let stalled = p.stalls(t0 + PATIENCE.stall, PATIENCE);
        assert_eq!(
            stalled,
            vec![Stalled {
                slot: 0,
                generation: g,
                how: "stalled: held credit and delivered nothing for 4.0 s".into()
            }]
        );
        assert!(p.slots.owner(0).is_none(), "its slot is free");
        assert_eq!(p.flow.outstanding(0), 0, "its credit is revoked");
        assert_eq!(p.ledger.metrics().actors_stalled, 1);
    }

    #[test]
    fn delivering_restarts_the_stall_clock_and_an_owner_without_credit_is_not_waited_on() {
        let (mut p, g) = owned(0, 5, Transport::Iceoryx2);
        let t0 = Instant::now();
        p.stalls(t0, PATIENCE);
        let v = Transport::Iceoryx2;
        let n = BATCH as usize;
        assert_eq!(
            p.take(&data(0, 5, g, 0), n, v, 0, &mut |_| true),
            Verdict::Data
        );
        // Its one batch of credit is used: nothing is outstanding, nobody waits on it.
        assert_eq!(p.stalls(t0 + 2 * PATIENCE.stall, PATIENCE), vec![]);
        assert!(p.slots.owner(0).is_some());
    }

    #[test]
    fn a_remote_owner_is_held_to_the_learners_lease() {
        let (mut p, _) = owned(2, 7, Transport::Zenoh);
        let t0 = Instant::now();
        p.stalls(t0, PATIENCE);
        let stalled = p.stalls(t0 + PATIENCE.lease, PATIENCE);
        assert_eq!(stalled.len(), 1);
        assert_eq!(
            stalled[0].how,
            "past the learner's 1.0 s lease: held credit and sent nothing for that long"
        );
    }

    #[test]
    fn a_crashed_actor_is_respawned_while_restarts_are_left() {
        let mut p = peers();
        let limit = 2;
        let mut restarts = 0;
        for expect in [1, 2] {
            let g = p.slots.reserve(1);
            let exit = Exited {
                index: 1,
                generation: g,
                how: "killed by signal 9 (SIGKILL)".into(),
                signal: Some(libc::SIGKILL),
            };
            assert_eq!(
                p.after_crash(&exit, &mut restarts, limit),
                AfterCrash::Respawn { restart: expect }
            );
        }
        let g = p.slots.reserve(1);
        let exit = Exited {
            index: 1,
            generation: g,
            how: "exited with status 1".into(),
            signal: None,
        };
        assert_eq!(
            p.after_crash(&exit, &mut restarts, limit),
            AfterCrash::GiveUp
        );
        assert_eq!(restarts, 2);
        assert_eq!(p.ledger.metrics().actor_restarts, 2);
    }

    #[test]
    fn a_bus_error_is_never_respawned() {
        let (mut p, g) = owned(0, 5, Transport::Iceoryx2);
        let exit = Exited {
            index: 0,
            generation: g,
            how: "killed by signal 7 (SIGBUS)".into(),
            signal: Some(libc::SIGBUS),
        };
        let mut restarts = 0;
        assert_eq!(p.after_crash(&exit, &mut restarts, 5), AfterCrash::BusError);
        assert_eq!(restarts, 0);
        assert!(p.slots.owner(0).is_none(), "its slot is free");
    }

    #[test]
    fn a_lost_remote_owner_frees_its_slot_and_says_how() {
        let (mut p, g) = owned(3, 8, Transport::Zenoh);
        let line = p.lost(3, g);
        assert_eq!(
            line,
            "actor 3 (joined by hand over zenoh) is gone; its slot is free"
        );
        assert!(p.slots.owner(3).is_none());
        assert_eq!(p.flow.outstanding(3), 0);
        let m = p.ledger.metrics();
        let a = m.actors.iter().find(|a| a.index == 3).expect("slot 3");
        assert_eq!(a.crashed.as_deref(), Some(gone_how(Transport::Zenoh)));
    }

    #[test]
    fn losing_an_incarnation_that_no_longer_owns_the_slot_leaves_the_new_owner() {
        let (mut p, g) = owned(0, 5, Transport::Iceoryx2);
        p.lose(0, g + 1, "a later incarnation's exit");
        assert_eq!(p.slots.owner(0).map(|o| o.generation), Some(g));
    }
}
