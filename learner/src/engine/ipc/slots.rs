//! Actor slots: who owns each one (a claim the learner accepted), the generation it gave
//! the owner, the env steps the slot has taken (where a new owner's schedule continues),
//! and the last claim it refused. Only an owner's messages are used.

use dqn_env::EnvId;
use dqn_wire::{BatchHeader, Credits, MAX_ACTORS, Refusal, SlotCredit, node_words};
use std::time::Instant;

/// The actor that owns a slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Owner {
    /// Its iceoryx2 node id.
    pub node: u128,
    /// The generation it was given.
    pub generation: u32,
    /// Since when it has held credit without delivering (None: not waiting on it).
    pub waiting_since: Option<Instant>,
}

#[derive(Debug, Clone, Default)]
struct Slot {
    owner: Option<Owner>,
    /// The generation of an actor the learner spawned into this slot and that has not
    /// claimed it yet.
    reserved: Option<u32>,
    steps: u64,
    refused: u128,
    refusal: u32,
    /// A remote actor's slot (Zenoh), else a local one's (iceoryx2).
    remote: bool,
}

/// What the learner answers a claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// The claimant owns the slot now, as this generation. `displaced` is a previous owner
    /// whose node was found dead, now replaced.
    Accept {
        /// The claimant's generation.
        generation: u32,
        /// The dead owner it replaces.
        displaced: Option<Owner>,
    },
    /// The claim is refused.
    Refuse(Refusal),
}

/// Every slot of a run.
#[derive(Debug, Clone)]
pub struct Slots {
    slots: Vec<Slot>,
    next_generation: u32,
}

/// What a claim must match.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Expected {
    /// Transitions per batch.
    pub batch_size: usize,
    /// Parameters of the network.
    pub num_params: usize,
    /// The network's head ([`dqn_wire::head_code`]).
    pub head: u32,
    /// The run's environment.
    pub env: dqn_env::EnvId,
}

impl Slots {
    /// `count` free slots (at most [`MAX_ACTORS`]), those in `remote` for remote actors,
    /// whose env steps so far are `steps` (missing entries: 0); generations are handed
    /// out from `next_generation`.
    pub fn new(
        count: usize,
        remote: std::ops::Range<usize>,
        next_generation: u32,
        steps: &[u64],
    ) -> Self {
        let slots = (0..count.min(MAX_ACTORS))
            .map(|i| Slot {
                steps: steps.get(i).copied().unwrap_or(0),
                remote: remote.contains(&i),
                ..Slot::default()
            })
            .collect();
        Self {
            slots,
            next_generation,
        }
    }

    fn take_generation(&mut self) -> u32 {
        let g = self.next_generation;
        self.next_generation = self.next_generation.saturating_add(1);
        g
    }

    /// Reserves slot `slot` for an actor about to be spawned; returns its generation.
    pub fn reserve(&mut self, slot: usize) -> u32 {
        let g = self.take_generation();
        self.slots[slot].reserved = Some(g);
        g
    }

    /// Drops the reservation of a spawned actor of `generation` that died before claiming.
    pub fn unreserve(&mut self, slot: usize, generation: u32) {
        if self.slots[slot].reserved == Some(generation) {
            self.slots[slot].reserved = None;
        }
    }

    /// The owner of `slot`, if any.
    pub fn owner(&self, slot: usize) -> Option<Owner> {
        self.slots.get(slot).and_then(|s| s.owner)
    }

    /// Mutable access to the owner of `slot` (its waiting clock).
    pub fn owner_mut(&mut self, slot: usize) -> Option<&mut Owner> {
        self.slots.get_mut(slot).and_then(|s| s.owner.as_mut())
    }

    /// True when `h` came from the owner of the slot it names, by the slot's transport
    /// (`via_remote`): a remote peer cannot pose as a local owner.
    pub fn is_owner(&self, h: &BatchHeader, via_remote: bool) -> bool {
        h.slot()
            .and_then(|s| self.slots.get(s))
            .filter(|s| s.remote == via_remote)
            .and_then(|s| s.owner)
            .is_some_and(|o| o.node == h.node_id() && o.generation == h.generation)
    }

    /// True when `slot` is a remote actor's.
    pub fn is_remote(&self, slot: usize) -> bool {
        self.slots.get(slot).is_some_and(|s| s.remote)
    }

    /// The owned slots, as (slot, owner).
    pub fn owned(&self) -> impl Iterator<Item = (usize, Owner)> + '_ {
        self.slots
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.owner.map(|o| (i, o)))
    }

    /// Decides the claim `h` (of a slot below the slot count) that came by the remote
    /// transport or not (`via_remote`); `alive` says whether a node is still alive. An
    /// accepted claim takes the slot.
    pub fn decide(
        &mut self,
        h: &BatchHeader,
        expected: Expected,
        via_remote: bool,
        alive: &mut dyn FnMut(u128) -> bool,
    ) -> Decision {
        let slot = h.actor as usize;
        let node = h.node_id();
        let refuse = |s: &mut Slot, r: Refusal| {
            s.refused = node;
            s.refusal = r as u32;
            Decision::Refuse(r)
        };
        if slot >= self.slots.len() {
            return Decision::Refuse(Refusal::NoSuchSlot);
        }
        if self.slots[slot].remote != via_remote {
            return refuse(&mut self.slots[slot], Refusal::Transport);
        }
        if h.batch_size as usize != expected.batch_size {
            return refuse(&mut self.slots[slot], Refusal::BatchSize);
        }
        let admitted = EnvId::of_wire(h.env, h.obs_dim, h.num_actions)
            .is_some_and(|actor| expected.env.admits(actor));
        if !admitted {
            return refuse(&mut self.slots[slot], Refusal::Env);
        }
        if h.num_params != expected.num_params as u64 || h.head != expected.head {
            return refuse(&mut self.slots[slot], Refusal::Shape);
        }
        let mut displaced = None;
        if let Some(o) = self.slots[slot].owner {
            if o.node == node {
                return Decision::Accept {
                    generation: o.generation,
                    displaced: None,
                };
            }
            if alive(o.node) {
                return refuse(&mut self.slots[slot], Refusal::Taken);
            }
            displaced = Some(o);
        }
        let generation = match self.slots[slot].reserved {
            Some(g) if g == h.generation => g,
            // The slot is kept for the actor the learner spawned into it.
            Some(_) => return refuse(&mut self.slots[slot], Refusal::Taken),
            None => self.take_generation(),
        };
        let s = &mut self.slots[slot];
        s.reserved = None;
        s.owner = Some(Owner {
            node,
            generation,
            waiting_since: None,
        });
        Decision::Accept {
            generation,
            displaced,
        }
    }

    /// Frees `slot`; returns its owner.
    pub fn free(&mut self, slot: usize) -> Option<Owner> {
        self.slots.get_mut(slot).and_then(|s| s.owner.take())
    }

    /// Records the env steps the slot's owner reports.
    pub fn progress(&mut self, slot: usize, env_steps: u64) {
        if let Some(s) = self.slots.get_mut(slot) {
            s.steps = s.steps.max(env_steps);
        }
    }

    /// Env steps of every slot.
    pub fn steps(&self) -> Vec<u64> {
        self.slots.iter().map(|s| s.steps).collect()
    }

    /// The next generation that would be handed out.
    pub fn next_generation(&self) -> u32 {
        self.next_generation
    }

    /// Records a refusal of `node`'s claim of `slot` decided before the claim could be
    /// read (it did not carry the run secret's tag); a slot beyond the run's is ignored.
    pub fn refuse(&mut self, slot: usize, node: u128, why: Refusal) {
        if let Some(s) = self.slots.get_mut(slot) {
            s.refused = node;
            s.refusal = why as u32;
        }
    }

    /// Writes the credits message into `out` (reused from one message to the next):
    /// `granted` (one per slot) with every slot's ownership and last refusal.
    pub fn write_credits(&self, granted: &[u64], out: &mut Credits) {
        out.slots.resize(self.slots.len(), SlotCredit::default());
        out.header.slots = self.slots.len() as u32;
        for (i, (c, s)) in out.slots.iter_mut().zip(&self.slots).enumerate() {
            let (owner, generation) = s
                .owner
                .map_or(([0; 2], 0), |o| (node_words(o.node), o.generation));
            *c = SlotCredit {
                granted: granted.get(i).copied().unwrap_or(0),
                owner,
                steps: s.steps,
                refused: node_words(s.refused),
                generation,
                refusal: s.refusal,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_wire::{ASSIGN_GENERATION, Kind, LAYOUT_VERSION, node_of};

    const EXPECTED: Expected = Expected {
        batch_size: 64,
        num_params: 100,
        head: 0,
        env: dqn_env::EnvId::CartPole,
    };

    fn credits(slots: &Slots) -> Credits {
        let mut c = Credits::default();
        slots.write_credits(&[], &mut c);
        c
    }

    fn claim(slot: u32, node: u128, generation: u32) -> BatchHeader {
        BatchHeader {
            layout: LAYOUT_VERSION,
            kind: Kind::Claim as u32,
            actor: slot,
            generation,
            node: node_words(node),
            batch_size: 64,
            num_params: 100,
            env: dqn_env::EnvId::CartPole.code(),
            obs_dim: 4,
            num_actions: 2,
            ..BatchHeader::default()
        }
    }

    #[test]
    fn a_spawned_actor_gets_its_reserved_slot_and_a_taken_slot_is_refused() {
        let mut slots = Slots::new(3, 0..0, 0, &[]);
        let g = slots.reserve(0);
        let mut alive = |_| true;
        // A hand-joined actor cannot take the slot kept for the spawned one.
        assert_eq!(
            slots.decide(&claim(0, 7, ASSIGN_GENERATION), EXPECTED, false, &mut alive),
            Decision::Refuse(Refusal::Taken)
        );
        assert_eq!(
            slots.decide(&claim(0, 5, g), EXPECTED, false, &mut alive),
            Decision::Accept {
                generation: g,
                displaced: None
            }
        );
        // Now owned by a live actor: refused, and the refusal names the claimant.
        assert_eq!(
            slots.decide(&claim(0, 9, ASSIGN_GENERATION), EXPECTED, false, &mut alive),
            Decision::Refuse(Refusal::Taken)
        );
        let c = credits(&slots);
        assert_eq!(c.slots.len(), 3, "one credit per slot of the run");
        assert_eq!(node_of(c.slots[0].owner), 5);
        assert_eq!(node_of(c.slots[0].refused), 9);
        assert_eq!(c.slots[0].refusal, Refusal::Taken as u32);
        assert!(slots.is_owner(
            &BatchHeader {
                kind: Kind::Data as u32,
                ..claim(0, 5, g)
            },
            false
        ));
        assert!(!slots.is_owner(&claim(0, 9, g), false), "another node");
        assert!(
            !slots.is_owner(&claim(0, 5, g + 1), false),
            "a stale generation"
        );
    }

    #[test]
    fn a_dead_owners_slot_goes_to_the_next_claimant_and_continues_its_steps() {
        let mut slots = Slots::new(3, 0..0, 4, &[0, 0, 1000]);
        let mut alive = |n| n != 7;
        let first = slots.decide(&claim(2, 7, ASSIGN_GENERATION), EXPECTED, false, &mut alive);
        assert_eq!(
            first,
            Decision::Accept {
                generation: 4,
                displaced: None
            }
        );
        slots.progress(2, 2500);
        let second = slots.decide(&claim(2, 8, ASSIGN_GENERATION), EXPECTED, false, &mut alive);
        let Decision::Accept {
            generation,
            displaced,
        } = second
        else {
            panic!("{second:?}");
        };
        assert_eq!((generation, displaced.map(|o| o.node)), (5, Some(7)));
        assert_eq!(credits(&slots).slots[2].steps, 2500);
    }

    #[test]
    fn another_batch_size_network_env_or_slot_is_refused() {
        let mut slots = Slots::new(2, 0..0, 0, &[]);
        let mut alive = |_| true;
        let mut h = claim(1, 3, ASSIGN_GENERATION);
        h.batch_size = 32;
        assert_eq!(
            slots.decide(&h, EXPECTED, false, &mut alive),
            Decision::Refuse(Refusal::BatchSize)
        );
        let mut h = claim(1, 3, ASSIGN_GENERATION);
        h.num_params = 99;
        assert_eq!(
            slots.decide(&h, EXPECTED, false, &mut alive),
            Decision::Refuse(Refusal::Shape)
        );
        let mut h = claim(1, 3, ASSIGN_GENERATION);
        h.head = 1;
        assert_eq!(
            slots.decide(&h, EXPECTED, false, &mut alive),
            Decision::Refuse(Refusal::Shape),
            "a dueling actor in a plain run"
        );
        let acrobot = dqn_env::EnvId::Acrobot;
        for (env, obs_dim, num_actions) in [(acrobot.code(), 4, 2), (1, 6, 2), (1, 4, 3), (0, 4, 2)]
        {
            let mut h = claim(1, 3, ASSIGN_GENERATION);
            (h.env, h.obs_dim, h.num_actions) = (env, obs_dim, num_actions);
            assert_eq!(
                slots.decide(&h, EXPECTED, false, &mut alive),
                Decision::Refuse(Refusal::Env),
                "{env} {obs_dim} {num_actions}"
            );
        }
        // An external run of width 4096 takes claims of that width only: one value more
        // or less, none at all, or more than a record carries, is refused.
        let wide = Expected {
            env: dqn_env::EnvId::external(4096, 2).expect("fits"),
            ..EXPECTED
        };
        let external = wide.env.code();
        for obs_dim in [4095, 4097, 0, u32::MAX] {
            let mut h = claim(1, 3, ASSIGN_GENERATION);
            (h.env, h.obs_dim, h.num_actions) = (external, obs_dim, 2);
            assert_eq!(
                slots.decide(&h, wide, false, &mut alive),
                Decision::Refuse(Refusal::Env),
                "width {obs_dim}"
            );
        }
        assert_eq!(
            slots.decide(&claim(2, 3, ASSIGN_GENERATION), EXPECTED, false, &mut alive),
            Decision::Refuse(Refusal::NoSuchSlot)
        );
        assert!(slots.owner(1).is_none());
    }

    #[test]
    fn each_slot_takes_claims_and_data_by_its_own_transport_only() {
        let mut slots = Slots::new(4, 1..3, 0, &[]);
        let mut alive = |_| true;
        assert!(!slots.is_remote(0) && slots.is_remote(1) && slots.is_remote(2));
        assert!(!slots.is_remote(3));
        for (slot, remote) in [(0, true), (1, false), (3, true)] {
            assert_eq!(
                slots.decide(
                    &claim(slot, 5, ASSIGN_GENERATION),
                    EXPECTED,
                    remote,
                    &mut alive
                ),
                Decision::Refuse(Refusal::Transport),
                "slot {slot} by {}",
                if remote { "zenoh" } else { "iceoryx2" }
            );
        }
        let Decision::Accept { generation, .. } =
            slots.decide(&claim(1, 5, ASSIGN_GENERATION), EXPECTED, true, &mut alive)
        else {
            panic!("a remote claim of a remote slot is accepted");
        };
        let data = BatchHeader {
            kind: Kind::Data as u32,
            ..claim(1, 5, generation)
        };
        assert!(slots.is_owner(&data, true));
        assert!(
            !slots.is_owner(&data, false),
            "a local sender cannot pose as the remote owner"
        );
    }
}
