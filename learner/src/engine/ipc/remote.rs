//! Pacing what goes to remote actors. Weights are clocked by what they acknowledge: a
//! new version goes out once a remote actor's batch says it acted with the last one sent
//! (or after [`REMOTE_WEIGHTS_AFTER`]), so a slow link carries one weights message at a
//! time, not a queue of stale ones in front of the credits (on a slow link queued weights
//! held the credits back: docs/remote.md). The latest credits go again every
//! [`REMOTE_CREDITS_EVERY`], so that one dropped under congestion is replaced.

use super::Runner;
use crate::engine::error::RunError;
use std::time::{Duration, Instant};

/// How often the latest credits are sent again to remote actors.
pub(super) const REMOTE_CREDITS_EVERY: Duration = Duration::from_millis(50);
/// How long staged weights wait for a remote actor to act with the last ones sent
/// before they go anyway.
pub(super) const REMOTE_WEIGHTS_AFTER: Duration = Duration::from_millis(50);

/// What was sent to remote actors, and when.
#[derive(Debug, Clone, Copy)]
pub(super) struct RemotePacing {
    /// The weights version last sent.
    sent: u64,
    /// The newest version a remote actor's batch was acted with.
    acked: u64,
    /// When weights were last sent.
    weights_at: Instant,
    /// When the credits were last sent again.
    credits_at: Instant,
}

impl RemotePacing {
    /// Nothing sent yet, as of `now`.
    pub fn new(now: Instant) -> Self {
        Self {
            sent: 0,
            acked: 0,
            weights_at: now,
            credits_at: now,
        }
    }

    /// Notes that a remote actor acted with weights `version`; true when the staged
    /// weights may go now.
    pub fn acted_with(&mut self, version: u64) -> bool {
        self.acked = self.acked.max(version);
        self.may_send()
    }

    /// True when the last weights sent were acted with.
    pub fn may_send(&self) -> bool {
        self.acked >= self.sent
    }

    /// Notes that weights `version` went at `now`.
    pub fn weights_sent(&mut self, version: u64, now: Instant) {
        self.sent = version;
        self.weights_at = now;
    }

    /// True when staged weights have waited long enough for an acknowledgement at `now`.
    pub fn weights_overdue(&self, now: Instant) -> bool {
        now.duration_since(self.weights_at) >= REMOTE_WEIGHTS_AFTER
    }

    /// True (and noted) when the credits are due to go again at `now`.
    pub fn credits_due(&mut self, now: Instant) -> bool {
        let due = now.duration_since(self.credits_at) >= REMOTE_CREDITS_EVERY;
        if due {
            self.credits_at = now;
        }
        due
    }
}

impl Runner<'_> {
    /// Publishes the staged weights to remote actors, if any wait.
    pub(super) fn send_remote_weights(&mut self) -> Result<(), RunError> {
        if let Some(remote) = &mut self.remote
            && let Some(version) = remote.send_weights()?
        {
            self.pacing.weights_sent(version, Instant::now());
        }
        Ok(())
    }

    /// A remote actor's batch was acted with weights `version`: the next may go.
    pub(super) fn remote_acted_with(&mut self, version: u64) -> Result<(), RunError> {
        if self.pacing.acted_with(version) {
            self.send_remote_weights()?;
        }
        Ok(())
    }

    /// Sends the latest credits to remote actors again when that is due.
    pub(super) fn refresh_remote_credits(&mut self) -> Result<(), RunError> {
        if let Some(remote) = &self.remote
            && self.pacing.credits_due(Instant::now())
        {
            remote.refresh()?;
        }
        Ok(())
    }

    /// Credits again when due, and staged weights that waited too long for an
    /// acknowledgement.
    pub(super) fn pace_remote(&mut self) -> Result<(), RunError> {
        self.refresh_remote_credits()?;
        if self
            .remote
            .as_ref()
            .is_some_and(dqn_wire::RemoteLearnerLink::weights_unsent)
            && self.pacing.weights_overdue(Instant::now())
        {
            self.send_remote_weights()?;
        }
        Ok(())
    }

    /// Shows remote actors their freed slots: one waits for this before it closes its
    /// session (closing a QUIC link drops what it has not delivered). Credits lost under
    /// congestion go again with the next refresh.
    pub(super) fn confirm_last_message(&mut self) {
        self.write_credits(true);
        if let Some(remote) = &mut self.remote {
            let _ = remote.grant(&self.peers.credits);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_wait_for_an_acknowledgement_or_their_timeout() {
        let t0 = Instant::now();
        let mut p = RemotePacing::new(t0);
        assert!(p.may_send(), "the first weights go at once");
        p.weights_sent(3, t0);
        assert!(!p.may_send());
        assert!(!p.acted_with(2), "an older version acknowledges nothing");
        assert!(!p.weights_overdue(t0 + REMOTE_WEIGHTS_AFTER / 2));
        assert!(p.weights_overdue(t0 + REMOTE_WEIGHTS_AFTER));
        assert!(p.acted_with(3));
        assert!(p.acted_with(1), "acknowledgements never go back");
    }

    #[test]
    fn credits_go_again_once_per_period() {
        let t0 = Instant::now();
        let mut p = RemotePacing::new(t0);
        assert!(!p.credits_due(t0 + REMOTE_CREDITS_EVERY / 2));
        assert!(p.credits_due(t0 + REMOTE_CREDITS_EVERY));
        assert!(!p.credits_due(t0 + REMOTE_CREDITS_EVERY + Duration::from_millis(1)));
        assert!(p.credits_due(t0 + 2 * REMOTE_CREDITS_EVERY));
    }
}
