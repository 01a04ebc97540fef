//! An env of any observation width, for throughput work: what a transition of D values
//! costs on its way to replay, with dynamics too cheap to hide it.
//!
//! Each episode draws a phase `p` (0 to [`PERIOD`] - 1) at reset. At step `t` the
//! observation's value `k` is `((p + t + k) mod PERIOD) / PERIOD`, so every value moves
//! and the first says where the episode is; action `(p + t) mod 2` earns 1, the other 0
//! (a policy can learn it from the first value). An episode terminates after
//! [`EPISODE_STEPS`] steps. Not a Gymnasium env: its observation is written into the
//! caller's slice rather than returned, so that any width costs only its writes.

use crate::EnvError;

/// Actions of the synthetic env.
pub const ACTIONS: u32 = 2;
/// Steps of every episode (it terminates after the last).
pub const EPISODE_STEPS: u32 = 100;
/// Period of the observation's values.
pub const PERIOD: u32 = 64;

/// A synthetic env of one width.
#[derive(Debug, Clone, PartialEq)]
pub struct Synthetic {
    dim: usize,
    phase: u32,
    steps: u32,
    running: bool,
}

/// What one step returns beside the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyntheticStep {
    /// Reward of the step.
    pub reward: f32,
    /// The episode ended on this step.
    pub terminated: bool,
}

impl Synthetic {
    /// An env of `dim` observation values (checked where the env is named), to be reset
    /// before it is stepped.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            phase: 0,
            steps: 0,
            running: false,
        }
    }

    /// The observation width.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Starts an episode at a phase drawn from `rng`.
    pub fn reset<R: rand::Rng + ?Sized>(&mut self, rng: &mut R) {
        self.phase = rng.next_u32() % PERIOD;
        self.steps = 0;
        self.running = true;
    }

    /// Writes the current observation into `out` (its `dim` values).
    pub fn observe(&self, out: &mut [f32]) {
        let start = self.phase + self.steps;
        for (k, v) in out.iter_mut().enumerate() {
            *v = ((start + k as u32) % PERIOD) as f32 / PERIOD as f32;
        }
    }

    /// Applies `action` for one step.
    pub fn step(&mut self, action: u32) -> Result<SyntheticStep, EnvError> {
        if !self.running {
            return Err(if self.steps == 0 {
                EnvError::NotReset
            } else {
                EnvError::EpisodeOver("terminated")
            });
        }
        if action >= ACTIONS {
            return Err(EnvError::InvalidAction {
                action,
                env: "synthetic",
                count: ACTIONS as usize,
            });
        }
        let reward = f32::from(u8::from(action == (self.phase + self.steps) % ACTIONS));
        self.steps += 1;
        let terminated = self.steps >= EPISODE_STEPS;
        self.running = !terminated;
        Ok(SyntheticStep { reward, terminated })
    }

    /// Steps taken in the current episode.
    pub fn episode_steps(&self) -> u32 {
        self.steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;

    #[test]
    fn an_episode_is_its_steps_of_moving_values_and_the_right_action_earns_one() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let mut env = Synthetic::new(130);
        assert_eq!(env.step(0), Err(EnvError::NotReset));
        env.reset(&mut rng);
        let (mut obs, mut next) = (vec![0.0; 130], vec![0.0; 130]);
        let mut ret = 0.0;
        for t in 0..EPISODE_STEPS {
            env.observe(&mut obs);
            assert!(obs.iter().all(|v| (0.0..1.0).contains(v)));
            // The first value tells the phase of the step: its right action.
            let right = (obs[0] * PERIOD as f32) as u32 % ACTIONS;
            let out = env.step(right).expect("running");
            ret += out.reward;
            assert_eq!(out.terminated, t + 1 == EPISODE_STEPS);
            env.observe(&mut next);
            assert_eq!(next[..129], obs[1..], "every value moves one place on");
        }
        assert_eq!(ret, EPISODE_STEPS as f32);
        assert_eq!(env.step(0), Err(EnvError::EpisodeOver("terminated")));
        env.reset(&mut rng);
        assert!(matches!(
            env.step(2),
            Err(EnvError::InvalidAction { count: 2, .. })
        ));
    }
}
