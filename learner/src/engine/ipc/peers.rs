//! The learner's book of its peers: who owns which slot ([`Slots`]), what each owner was
//! granted ([`FlowControl`]) and what each sent ([`Ledger`]). The inbox and the
//! supervisor change it and say what is to be done; the runner does it.

use super::credits::FlowControl;
use super::ledger::{Ledger, LedgerState, Transport};
use super::slots::{Expected, Slots};
use dqn_wire::Credits;
use std::ops::Range;

/// Slot ownership, credit and accounts of one run's actors.
#[derive(Debug)]
pub(super) struct Peers {
    /// Who owns each slot.
    pub slots: Slots,
    /// What each incarnation sent, and the learner's own work.
    pub ledger: Ledger,
    /// Credit granted to each owner.
    pub flow: FlowControl,
    /// What a claim must match.
    pub expected: Expected,
    /// The credits message last written, reused from one to the next.
    pub credits: Credits,
}

impl Peers {
    /// The book of a run with `max_actors` slots (those in `remote` for remote actors),
    /// continuing a checkpoint's generations, slot steps and counts when resumed.
    pub fn new(
        max_actors: usize,
        remote: Range<usize>,
        expected: Expected,
        resumed: Option<(u32, Vec<u64>, LedgerState)>,
    ) -> Self {
        let (next_generation, slot_steps, ledger) = match resumed {
            Some((g, steps, ledger)) => (g, steps, Some(ledger)),
            None => (0, Vec::new(), None),
        };
        Self {
            slots: Slots::new(max_actors, remote, next_generation, &slot_steps),
            ledger: Ledger::new(max_actors, ledger),
            flow: FlowControl::new(max_actors),
            expected,
            credits: Credits::new(max_actors),
        }
    }

    /// Ends incarnation `generation`'s ownership of `slot` (`how` it was lost): its
    /// credit is revoked and the slot freed, unless another incarnation owns it by now.
    pub fn lose(&mut self, slot: usize, generation: u32, how: &str) {
        self.ledger
            .crashed(slot as u32, generation, how.to_string());
        if self
            .slots
            .owner(slot)
            .is_some_and(|o| o.generation == generation)
        {
            let used = self.ledger.used(slot as u32, generation);
            self.flow.release(slot, used);
            self.slots.free(slot);
        }
    }

    /// The learner is not receiving: no owner is waited on.
    pub fn restart_stall_clocks(&mut self) {
        let owned: Vec<usize> = self.slots.owned().map(|(s, _)| s).collect();
        for slot in owned {
            if let Some(o) = self.slots.owner_mut(slot) {
                o.waiting_since = None;
            }
        }
    }

    /// The transport of `slot`'s owners.
    pub fn transport(&self, slot: usize) -> Transport {
        if self.slots.is_remote(slot) {
            Transport::Zenoh
        } else {
            Transport::Iceoryx2
        }
    }
}

/// A book and messages for the inbox's and supervisor's tests.
#[cfg(test)]
pub(super) mod fixture {
    use super::*;
    use dqn_wire::{ASSIGN_GENERATION, BatchHeader, Kind, LAYOUT_VERSION, node_words};

    /// Transitions per batch in these tests.
    pub const BATCH: u32 = 8;

    /// Four slots, 2 and 3 for remote actors, none resumed.
    pub fn peers() -> Peers {
        Peers::new(
            4,
            2..4,
            Expected {
                batch_size: BATCH as usize,
                num_params: 100,
                head: 0,
                env: dqn_env::EnvId::CartPole,
            },
            None,
        )
    }

    /// A claim of `slot` by `node`, joined by hand.
    pub fn claim(slot: u32, node: u128) -> BatchHeader {
        BatchHeader {
            layout: LAYOUT_VERSION,
            kind: Kind::Claim as u32,
            actor: slot,
            generation: ASSIGN_GENERATION,
            node: node_words(node),
            batch_size: BATCH,
            num_params: 100,
            env: dqn_env::EnvId::CartPole.code(),
            obs_dim: 4,
            num_actions: 2,
            ..BatchHeader::default()
        }
    }

    /// Data batch `seq` of `slot`'s owner `node` as generation `generation`.
    pub fn data(slot: u32, node: u128, generation: u32, seq: u64) -> BatchHeader {
        BatchHeader {
            kind: Kind::Data as u32,
            generation,
            seq,
            count: BATCH,
            env_steps: (seq + 1) * u64::from(BATCH),
            ..claim(slot, node)
        }
    }

    /// The last message of `slot`'s owner, after `sent` data batches.
    pub fn last(slot: u32, node: u128, generation: u32, sent: u64) -> BatchHeader {
        BatchHeader {
            kind: Kind::Last as u32,
            generation,
            seq: sent,
            ..claim(slot, node)
        }
    }
}
