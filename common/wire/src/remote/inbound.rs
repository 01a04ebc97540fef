//! What the learner's end across hosts hands the learner: decoded batches, what could not
//! be used, the limits a listening session enforces and what it refused. Plain data, there
//! with or without the Zenoh transport.

use super::codec::DecodeError;
use super::secret::TAG_LEN;
use crate::RecordLayout;
use crate::messages::BatchHeader;
use crate::transport::Incoming;
use std::mem::size_of;

/// One batch from a remote actor, its tag checked and decoded (its header not yet
/// checked by the learner).
#[derive(Debug, Clone, PartialEq)]
pub struct RemoteBatch {
    pub(crate) header: BatchHeader,
    /// Its records' words, of the run's width (the decoder checked their length).
    pub(crate) words: Vec<f32>,
}

impl Incoming for RemoteBatch {
    fn header(&self) -> &BatchHeader {
        &self.header
    }

    fn words(&self) -> &[f32] {
        &self.words
    }
}

/// What arrived from a remote actor.
#[derive(Debug, Clone, PartialEq)]
pub enum RemoteMessage {
    /// A message with the run secret's tag that decodes: a claim, a batch, a last message.
    Batch(RemoteBatch),
    /// Bytes with the run secret's tag that are no message (another layout, a wrong
    /// length): to be counted.
    Malformed(DecodeError),
    /// A claim without the run secret's tag (already counted): to be refused, so that
    /// its sender learns why. Nothing else in it is used.
    UnauthenticatedClaim(BatchHeader),
}

/// How much one remote slot may have in the learner's queue, and how large a message
/// may be: a peer past either has its messages refused and counted, so that no peer can
/// exhaust the learner's memory or crowd out the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ListenLimits {
    /// Transitions in a batch (the run's actor batch size).
    pub batch_size: usize,
    /// The run's records (their width decides a batch's bytes).
    pub layout: RecordLayout,
    /// Messages of one slot waiting in the queue (its credit window, its claim and its
    /// last message).
    pub per_slot: usize,
}

impl ListenLimits {
    /// Bytes of the largest message a remote actor may send.
    pub fn max_message(&self) -> usize {
        size_of::<BatchHeader>()
            .saturating_add(self.batch_size.saturating_mul(self.layout.bytes()))
            .saturating_add(TAG_LEN)
    }
}

/// What the learner refused from remote peers before using anything in it.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RemoteRefusals {
    /// Connections refused in the TLS handshake (no certificate, one of another CA,
    /// plain TCP to a TLS port); `None` where they could not be counted.
    pub tls_handshakes: Option<u64>,
    /// Why the first was refused, in Zenoh's words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_tls_refusal: Option<String>,
    /// Messages without the run secret's tag (another secret, or none).
    pub unauthenticated: u64,
    /// Messages larger than the largest batch of the run.
    pub oversized: u64,
    /// Messages of a slot that already had its whole window waiting in the queue (a peer
    /// sending past its credit).
    pub flooded: u64,
    /// Messages dropped because the whole queue was full.
    pub overflowed: u64,
}
