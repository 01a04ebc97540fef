//! The `#[repr(C)]` zero-copy messages between actor and learner processes.
//!
//! Transitions travel as a slice `[Transition]` with a [`BatchHeader`]; weights as a slice
//! `[f32]` (the flat layout of [`crate::qnet`]) with a [`WeightsHeader`]; credits as one
//! [`Credits`] value. Every message carries [`LAYOUT_VERSION`] so that a peer built with
//! another layout is refused.

use iceoryx2::prelude::ZeroCopySend;

/// Changes whenever a message layout changes.
pub const LAYOUT_VERSION: u32 = 3;

/// Most actors one run can have (the size of [`Credits::granted`]).
pub const MAX_ACTORS: usize = 64;

/// Header of one batch of transitions from one actor.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct BatchHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// Index of the sending actor.
    pub actor: u32,
    /// Incarnation of the actor: 0 for the first process in its slot, a new number for
    /// every respawn (its sequence numbers start again at 0).
    pub generation: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// 0, 1, 2, ... per actor incarnation: a gap means lost batches.
    pub seq: u64,
    /// Transitions the actor refused to send so far (non-finite values).
    pub rejected: u64,
    /// Version of the weights the actor acted with (0: its initial weights).
    pub policy_version: u64,
    /// [`crate::clock::monotonic_ns`] when the batch was sent.
    pub send_time_ns: u64,
    /// Publish -> applied time of the weights the actor applied since its last batch, in
    /// ns (0: none applied).
    pub weight_staleness_ns: u64,
    /// The actor's env steps so far, this batch included.
    pub env_steps: u64,
    /// Epsilon at the batch's last step.
    pub epsilon: f64,
    /// 1 on the actor's last message: no transitions, `seq` is the number of batches sent.
    pub last: u32,
    /// Transitions in the payload.
    pub count: u32,
}

/// Header of one weights broadcast from the learner.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct WeightsHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// 1 tells every actor to finish: send its last message and exit.
    pub stop: u32,
    /// Process id of the learner, so that actors notice at once when it dies.
    pub learner_pid: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Increases with every broadcast, starting at 1.
    pub version: u64,
    /// Gradient steps behind these weights.
    pub updates: u64,
    /// [`crate::clock::monotonic_ns`] when published.
    pub publish_time_ns: u64,
}

/// Flow control, learner -> actors: actor `i` may have sent `granted[i]` batches in all.
/// An actor steps its env only while it holds a credit, so a batch is fresh when sent
/// and no actor can crowd the others out of the learner's queue.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Credits {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Batches each actor may have sent in total.
    pub granted: [u64; MAX_ACTORS],
}

impl BatchHeader {
    /// True for the actor's final message (no transitions).
    pub fn is_last(&self) -> bool {
        self.last != 0
    }

    /// The sending actor's slot, if it is one a run can have.
    pub fn slot(&self) -> Option<usize> {
        let i = self.actor as usize;
        (i < MAX_ACTORS).then_some(i)
    }
}
