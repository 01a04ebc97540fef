//! The `#[repr(C)]` zero-copy messages between actor and learner processes.
//!
//! Transitions travel as records ([`crate::record`]) of the run's observation width, a
//! slice `[f32]` of `count` records at the run's stride, with a [`BatchHeader`]; the
//! width is the claim's and the weights' `obs_dim`. Weights travel as a slice
//! `[f32]` (the flat layout of [`dqn_nn::qnet`]) with a [`WeightsHeader`]; credits and slot
//! ownership as a slice `[SlotCredit]`, one per slot of the run, with a
//! [`CreditsHeader`]. Every message carries [`LAYOUT_VERSION`] so that a peer built with
//! another layout is refused.
//!
//! The claim protocol: an actor's first message is a claim ([`Kind::Claim`]) of its slot,
//! naming itself by its iceoryx2 node id. The learner answers in the credits: the slot's
//! owner becomes the claimant (with the generation it is given and the env steps the slot
//! has taken, where its epsilon schedule continues), or the claimant is named in the
//! slot's refusal with the reason. Only the owner's batches are stored; the owner's final
//! message ([`Kind::Last`]) frees the slot.
//!
//! Each type has a fixed iceoryx2 type name (`dqn::BatchHeader`, ...), not the Rust
//! path, which a module move would change: peers in other languages (the Python actor)
//! name the same types. iceoryx2 compares name, size and alignment when a service is
//! opened; [`LAYOUT_VERSION`] guards what those do not see. `docs/wire.md` is the spec.

use iceoryx2::prelude::ZeroCopySend;

/// Changes whenever a message layout changes.
pub const LAYOUT_VERSION: u32 = 11;

/// Most actor slots one run can have (local, remote and joined by hand together). The
/// credits carry one [`SlotCredit`] per slot of the run, not per possible slot, so a
/// small run sends a small message.
pub const MAX_ACTORS: usize = 256;

/// A claim's generation when the actor asks the learner to assign one (an actor joined
/// by hand); the learner gives the actors it spawns their generation.
pub const ASSIGN_GENERATION: u32 = u32::MAX;

/// What a [`BatchHeader`] introduces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Kind {
    /// Transitions.
    Data = 0,
    /// A claim of the actor's slot (no transitions).
    Claim = 1,
    /// The actor's final message (no transitions): `seq` is the number of batches sent.
    Last = 2,
}

impl Kind {
    /// The kind a header's `kind` field names, if any.
    pub fn of(raw: u32) -> Option<Self> {
        match raw {
            0 => Some(Self::Data),
            1 => Some(Self::Claim),
            2 => Some(Self::Last),
            _ => None,
        }
    }
}

/// Why the learner refused a claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Refusal {
    /// Another live actor owns the slot.
    Taken = 1,
    /// The actor's batch size is not the run's.
    BatchSize = 2,
    /// The actor's network has another number of parameters.
    Shape = 3,
    /// The run has no such slot.
    NoSuchSlot = 4,
    /// The actor steps another environment than the run's.
    Env = 5,
    /// The slot belongs to the other transport (a remote actor claimed a local slot, or
    /// a local actor a remote one).
    Transport = 6,
    /// A remote actor's claim did not carry the run secret's tag.
    Secret = 7,
}

impl Refusal {
    /// The refusal a `refusal` code names, if any.
    pub fn of(raw: u32) -> Option<Self> {
        match raw {
            1 => Some(Self::Taken),
            2 => Some(Self::BatchSize),
            3 => Some(Self::Shape),
            4 => Some(Self::NoSuchSlot),
            5 => Some(Self::Env),
            6 => Some(Self::Transport),
            7 => Some(Self::Secret),
            _ => None,
        }
    }
}

/// An actor's identity on the wire: its iceoryx2 node id, split in two words.
pub fn node_words(id: u128) -> [u64; 2] {
    [id as u64, (id >> 64) as u64]
}

/// The node id that [`node_words`] split.
pub fn node_of(words: [u64; 2]) -> u128 {
    u128::from(words[0]) | (u128::from(words[1]) << 64)
}

/// Header of one message from one actor: a claim, a batch of transitions, or its last.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("dqn::BatchHeader")]
pub struct BatchHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// A [`Kind`].
    pub kind: u32,
    /// Index of the sending actor (its slot).
    pub actor: u32,
    /// Incarnation of the actor in its slot (given by the learner; in a claim, the one the
    /// learner reserved for it, or [`ASSIGN_GENERATION`]).
    pub generation: u32,
    /// The sender's iceoryx2 node id ([`node_words`]): who claims, who sends.
    pub node: [u64; 2],
    /// 0, 1, 2, ... per actor incarnation: a gap means lost batches.
    pub seq: u64,
    /// Transitions the actor refused to send so far (non-finite values).
    pub rejected: u64,
    /// Version of the weights the actor acted with (0: its initial weights).
    pub policy_version: u64,
    /// [`dqn_os::clock::monotonic_ns`] when the message was sent.
    pub send_time_ns: u64,
    /// Publish -> applied time of the weights the actor applied since its last batch, in
    /// ns (0: none applied).
    pub weight_staleness_ns: u64,
    /// The slot's env steps so far (all its incarnations), this batch included.
    pub env_steps: u64,
    /// Epsilon at the batch's last step.
    pub epsilon: f64,
    /// Transitions in the payload: records of the run's width, so the payload is
    /// `count` times the run's stride f32 words.
    pub count: u32,
    /// Claim only: transitions per batch the actor will send.
    pub batch_size: u32,
    /// Claim only: parameters of the actor's network.
    pub num_params: u64,
    /// Claim only: the actor's environment ([`dqn_env::EnvId::code`]).
    pub env: u32,
    /// Claim only: its observation length (the width of its records, 1 to
    /// [`crate::MAX_OBS_WIDTH`]).
    pub obs_dim: u32,
    /// Claim only: its number of actions.
    pub num_actions: u32,
    /// Env lanes interleaved in the payload (a vector env stepped in lockstep):
    /// transition `i` belongs to lane `i % lanes`, so `count` is a multiple of it; 0 and
    /// 1 both mean one env. The learner follows each lane's episodes apart.
    pub lanes: u32,
    /// Claim only: the actor's network head ([`head_code`]: 0 plain Q, 1 dueling).
    pub head: u32,
    /// Data: 1 when every transition's `priority` is the actor's |TD error| for it, 0
    /// when the actor scores none (its priorities are 0 and unread).
    pub scored: u32,
}

/// The wire code of a network head.
pub fn head_code(head: dqn_nn::Head) -> u32 {
    match head {
        dqn_nn::Head::Q => 0,
        dqn_nn::Head::Dueling => 1,
    }
}

/// Most env lanes one actor may interleave in its batches.
pub const MAX_LANES: u32 = 1024;

/// Header of one weights broadcast from the learner.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("dqn::WeightsHeader")]
pub struct WeightsHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// 1 tells every actor to finish: send its last message and exit.
    pub stop: u32,
    /// Process id of the learner, so that actors notice at once when it dies.
    pub learner_pid: u32,
    /// The run's environment ([`dqn_env::EnvId::code`]): an actor of another refuses it.
    pub env: u32,
    /// The run's observation length: the width of its records.
    pub obs_dim: u32,
    /// The run's number of actions.
    pub num_actions: u32,
    /// Increases with every broadcast, starting at 1.
    pub version: u64,
    /// Gradient steps behind these weights.
    pub updates: u64,
    /// [`dqn_os::clock::monotonic_ns`] when published.
    pub publish_time_ns: u64,
}

/// Header of the credits, learner -> actors (the latest value wins): flow control, slot
/// ownership and the stop order. An actor steps its env only while it holds a credit, so
/// a batch is fresh when sent and no actor can crowd the others out of the learner's
/// queue. The payload is one [`SlotCredit`] per slot of the run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("dqn::CreditsHeader")]
pub struct CreditsHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// 1 tells every actor to finish: send its last message and exit.
    pub stop: u32,
    /// Process id of the learner.
    pub learner_pid: u32,
    /// Slots of the run: the payload's length.
    pub slots: u32,
}

/// One actor slot's credit, owner and last refusal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("dqn::SlotCredit")]
pub struct SlotCredit {
    /// Batches the slot's owner may have sent in total.
    pub granted: u64,
    /// Node id of the slot's owner ([0, 0]: free).
    pub owner: [u64; 2],
    /// Env steps the slot had taken when its owner claimed it.
    pub steps: u64,
    /// Node id of the last claimant the slot refused.
    pub refused: [u64; 2],
    /// Generation given to the slot's owner.
    pub generation: u32,
    /// Why the last claimant was refused (a [`Refusal`]).
    pub refusal: u32,
}

/// The whole credits message as the learner builds it: the header and every slot's part.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Credits {
    /// Layout, stop order, learner pid and slot count (kept equal to `slots.len()` by
    /// the links that send it).
    pub header: CreditsHeader,
    /// One per slot of the run.
    pub slots: Vec<SlotCredit>,
}

impl Credits {
    /// Credits for `slots` slots, nothing granted.
    pub fn new(slots: usize) -> Self {
        Self {
            header: CreditsHeader {
                layout: LAYOUT_VERSION,
                slots: slots as u32,
                ..CreditsHeader::default()
            },
            slots: vec![SlotCredit::default(); slots],
        }
    }

    /// What the credits say of slot `index`.
    pub fn of_slot(&self, index: usize) -> SlotCredits {
        SlotCredits {
            header: self.header,
            slot: self.slots.get(index).copied(),
        }
    }
}

/// What an actor reads of the credits: the header and its own slot's part (None when the
/// run has no such slot).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SlotCredits {
    /// Layout, stop order, learner pid and the run's slot count.
    pub header: CreditsHeader,
    /// The slot's part.
    pub slot: Option<SlotCredit>,
}

impl BatchHeader {
    /// The message's kind, if it names one.
    pub fn kind(&self) -> Option<Kind> {
        Kind::of(self.kind)
    }

    /// True for the actor's final message.
    pub fn is_last(&self) -> bool {
        self.kind == Kind::Last as u32
    }

    /// The sender's node id.
    pub fn node_id(&self) -> u128 {
        node_of(self.node)
    }

    /// The env lanes the payload interleaves (at least 1).
    pub fn lane_count(&self) -> u32 {
        self.lanes.max(1)
    }

    /// The sending actor's slot, if it is one a run can have.
    pub fn slot(&self) -> Option<usize> {
        let i = self.actor as usize;
        (i < MAX_ACTORS).then_some(i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_ids_survive_the_split() {
        for id in [
            0u128,
            1,
            u128::MAX,
            0x0123_4567_89ab_cdef_fedc_ba98_7654_3210,
        ] {
            assert_eq!(node_of(node_words(id)), id);
        }
    }

    #[test]
    fn kinds_and_refusals_read_back_and_unknown_codes_do_not() {
        for k in [Kind::Data, Kind::Claim, Kind::Last] {
            assert_eq!(Kind::of(k as u32), Some(k));
        }
        assert_eq!(Kind::of(7), None);
        for r in [
            Refusal::Taken,
            Refusal::BatchSize,
            Refusal::Shape,
            Refusal::NoSuchSlot,
            Refusal::Env,
            Refusal::Transport,
        ] {
            assert_eq!(Refusal::of(r as u32), Some(r));
        }
        assert_eq!(Refusal::of(0), None);
    }
}
