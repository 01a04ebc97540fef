//! One environment transition, laid out for zero-copy transport between processes.

use dqn_env::{EnvSpec, Observation};
use iceoryx2::prelude::ZeroCopySend;

/// Most env steps one stored transition may span (`--n-step`).
pub const MAX_N_STEP: u16 = 10;

/// `(s, a, r, s', terminated)`, over `steps` env steps. A truncated episode is NOT
/// terminal: its `next_obs` still has a value, so `terminated` is false and the learner
/// bootstraps from it.
///
/// Actors send single steps (`steps == 1`); the learner folds them into the n-step
/// transitions it stores, whose `reward` is the discounted sum of `steps` rewards and
/// whose bootstrap is discounted by `gamma^steps`.
///
/// An actor that scores its steps (Ape-X) puts the step's |TD error| under its own copy
/// of the network in `priority`, and says so in its batch header; prioritized replay then
/// starts the transition there instead of at the largest priority seen.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[repr(C)]
#[type_name("dqn::Transition")]
pub struct Transition {
    /// Observation the action was taken in.
    pub obs: Observation,
    /// Observation after the step.
    pub next_obs: Observation,
    /// Action taken (`0..num_actions`).
    pub action: u32,
    /// Reward received (over `steps` steps: their discounted sum).
    pub reward: f32,
    /// 1 when the episode terminated on this step (no bootstrap), 0 otherwise.
    pub terminated: u8,
    /// 1 when the time limit ended the episode on this step (still bootstrapped).
    pub truncated: u8,
    /// Env steps from `obs` to `next_obs`: 1 from actors, up to [`MAX_N_STEP`] in replay.
    pub steps: u16,
    /// |TD error| of the step under the sending actor's network (>= 0; 0 from an actor
    /// that does not score its steps, whose batch header says so).
    pub priority: f32,
}

impl Default for Transition {
    /// A single step of zeros.
    fn default() -> Self {
        Self {
            obs: Observation::default(),
            next_obs: Observation::default(),
            action: 0,
            reward: 0.0,
            terminated: 0,
            truncated: 0,
            steps: 1,
            priority: 0.0,
        }
    }
}

impl Transition {
    /// True when this step ended its episode, either way.
    pub fn episode_end(&self) -> bool {
        self.terminated != 0 || self.truncated != 0
    }

    /// True when every float the env produced (observations, reward) is finite.
    pub fn is_finite(&self) -> bool {
        self.obs.iter().chain(&self.next_obs).all(|v| v.is_finite()) && self.reward.is_finite()
    }

    /// True when the fields beside the observations fit a run on `env`: one of its
    /// actions, 0/1 flags, 1 to [`MAX_N_STEP`] steps, a finite priority >= 0 (the reward's
    /// finiteness is [`Self::is_finite`]'s). A [`crate::Record`] is held to the same.
    pub(crate) fn fields_valid(&self, env: &EnvSpec) -> bool {
        (self.action as usize) < env.num_actions
            && self.terminated <= 1
            && self.truncated <= 1
            && (1..=MAX_N_STEP).contains(&self.steps)
            && self.priority.is_finite()
            && self.priority >= 0.0
    }

    /// True when the transition may be stored in a run on `env`: finite, one of its
    /// actions, 0/1 flags, 1 to [`MAX_N_STEP`] steps, a finite priority >= 0, and 0 in
    /// the observation slots the env does not use.
    pub fn is_valid(&self, env: &EnvSpec) -> bool {
        self.is_finite()
            && self.fields_valid(env)
            && self.obs[env.obs_dim..]
                .iter()
                .chain(&self.next_obs[env.obs_dim..])
                .all(|&v| v == 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_env::EnvId;

    #[test]
    fn non_finite_values_and_bad_actions_are_invalid() {
        let ok = Transition {
            action: 1,
            reward: 1.0,
            ..Transition::default()
        };
        let cartpole = &EnvId::CartPole.spec();
        assert!(ok.is_valid(cartpole));
        assert_eq!(std::mem::size_of::<Transition>(), 64);
        let mut t = ok;
        t.obs[2] = f32::NAN;
        assert!(!t.is_valid(cartpole));
        let mut t = ok;
        t.next_obs[0] = f32::INFINITY;
        assert!(!t.is_valid(cartpole));
        let mut t = ok;
        t.reward = f32::NEG_INFINITY;
        assert!(!t.is_valid(cartpole));
        let mut t = ok;
        t.action = 2;
        assert!(!t.is_valid(cartpole));
        let mut t = ok;
        t.terminated = 7;
        assert!(!t.is_valid(cartpole));
        let mut t = ok;
        t.steps = 0;
        assert!(!t.is_valid(cartpole));
        t.steps = MAX_N_STEP + 1;
        assert!(!t.is_valid(cartpole));
        t.steps = MAX_N_STEP;
        assert!(t.is_valid(cartpole));
        let mut t = ok;
        t.priority = 2.5;
        assert!(t.is_valid(cartpole));
        for bad in [-1e-3, f32::NAN, f32::INFINITY] {
            t.priority = bad;
            assert!(!t.is_valid(cartpole), "priority {bad}");
        }
        let mut t = ok;
        t.obs[4] = 0.5;
        assert!(!t.is_valid(cartpole));
        assert!(t.is_valid(&EnvId::Acrobot.spec()));
        let mut t = ok;
        t.action = 2;
        assert!(t.is_valid(&EnvId::MountainCar.spec()));
    }
}
