//! One environment transition, laid out for zero-copy transport between processes.

use crate::cartpole::Observation;
use iceoryx2::prelude::ZeroCopySend;

/// `(s, a, r, s', terminated)`. A truncated episode is NOT terminal: its `next_obs` still
/// has a value, so `terminated` is false and the learner bootstraps from it.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Transition {
    /// Observation the action was taken in.
    pub obs: Observation,
    /// Observation after the step.
    pub next_obs: Observation,
    /// Action taken (0 or 1).
    pub action: u32,
    /// Reward received.
    pub reward: f32,
    /// 1 when the episode terminated on this step (no bootstrap), 0 otherwise.
    pub terminated: u32,
    /// 1 when the time limit ended the episode on this step (still bootstrapped).
    pub truncated: u32,
}

impl Transition {
    /// True when this step ended its episode, either way.
    pub fn episode_end(&self) -> bool {
        self.terminated != 0 || self.truncated != 0
    }

    /// True when every float in the transition is finite.
    pub fn is_finite(&self) -> bool {
        self.obs.iter().chain(&self.next_obs).all(|v| v.is_finite()) && self.reward.is_finite()
    }
}
