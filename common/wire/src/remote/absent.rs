//! The learner's end across hosts in a build without the Zenoh transport: a type with no
//! values. Code that serves remote actors compiles unchanged and holds `None`; asking to
//! listen is the one thing it can do, and it is refused.

use super::{ListenLimits, RemoteConfig, RemoteMessage, RemoteRefusals};
use crate::error::WireError;
use crate::messages::{Credits, WeightsHeader};
use std::time::Duration;

/// No Zenoh session can exist in this build (see [`super::AVAILABLE`]).
#[derive(Debug)]
pub enum RemoteLearnerLink {}

impl RemoteLearnerLink {
    /// Refused: this build has no Zenoh transport.
    pub fn listen(
        _run: &str,
        cfg: &RemoteConfig,
        _queue: usize,
        _limits: ListenLimits,
        _wake: impl Fn() + Send + Sync + 'static,
    ) -> Result<Self, WireError> {
        Err(WireError::Session {
            endpoint: cfg.endpoint.clone(),
            listening: true,
            source: "this build has no remote transport (the remote feature is off)".into(),
        })
    }

    /// The endpoint it listens on.
    pub fn endpoint(&self) -> &str {
        match *self {}
    }

    /// The next message from a remote actor.
    pub fn receive(&self) -> Option<RemoteMessage> {
        match *self {}
    }

    /// What was refused before it was used.
    pub fn refusals(&self) -> RemoteRefusals {
        match *self {}
    }

    /// Stages weights for the remote actors.
    pub fn stage(&mut self, _header: &WeightsHeader, _params: &[f32]) {
        match *self {}
    }

    /// Sends the staged weights.
    pub fn send_weights(&mut self) -> Result<Option<u64>, WireError> {
        match *self {}
    }

    /// Whether staged weights wait.
    pub fn weights_unsent(&self) -> bool {
        match *self {}
    }

    /// Publishes the credits.
    pub fn grant(&mut self, _credits: &Credits) -> Result<(), WireError> {
        match *self {}
    }

    /// Sends the latest credits again.
    pub fn refresh(&self) -> Result<(), WireError> {
        match *self {}
    }

    /// Whether a node's token is gone.
    pub fn is_gone(&self, _node: u128) -> bool {
        match *self {}
    }

    /// How long a node's token has been gone.
    pub fn gone_for(&self, _node: u128) -> Option<Duration> {
        match *self {}
    }

    /// Whether a node's token is there.
    pub fn is_alive(&self, _node: u128) -> bool {
        match *self {}
    }

    /// Closes the session.
    pub fn close(self) -> Result<(), WireError> {
        match self {}
    }
}
