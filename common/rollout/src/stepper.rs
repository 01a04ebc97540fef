//! One stream of experience: an environment, an epsilon schedule and a policy in,
//! storable transitions out, with the episode bookkeeping. The actor process and the
//! synchronous engine both step through this, so they act the same way.

use crate::schedule::Schedule;
use crate::score::Scorer;
use crate::seed::{self, Rng, Stream};
use dqn_env::{AnyEnv, Env, EnvError, EnvId, Observation};
use dqn_nn::qnet::{Activations, QNetwork, argmax};
use dqn_wire::Transition;
use rand::RngExt;

/// Consecutive refused transitions after which the env counts as broken.
pub(crate) const MAX_CONSECUTIVE_REJECTS: u32 = 1000;

/// The stream index of actor `index` in incarnation `generation`: distinct for every pair,
/// and never 0, which the synchronous engine's single stream uses.
pub fn actor_stream(index: u32, generation: u32) -> u64 {
    u64::from(generation) * dqn_wire::MAX_ACTORS as u64 + u64::from(index) + 1
}

/// The exploration half of an epsilon-greedy choice at `epsilon` among `actions`, drawn
/// from `rng` exactly as [`QNetwork::epsilon_greedy`] draws it: a random action, or None
/// when the greedy one is to be taken.
pub(crate) fn explore(rng: &mut Rng, epsilon: f64, actions: u32) -> Option<u32> {
    (rng.random::<f64>() < epsilon).then(|| rng.random_range(0..actions))
}

/// An episode that a step ended (or, by default, one not begun).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Episode {
    /// Sum of its rewards.
    pub ret: f64,
    /// Its steps.
    pub length: u32,
}

/// What one [`Stepper::step`] produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The transition to store.
    pub transition: Transition,
    /// Epsilon the action was chosen with.
    pub epsilon: f64,
    /// The episode this step ended, if it ended one.
    pub episode: Option<Episode>,
}

/// Everything a stepper carries, for checkpoints: restoring it continues exactly.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepperState {
    /// The env's f64 state.
    pub env_state: Vec<f64>,
    /// Steps of the running episode.
    pub episode_steps: u32,
    /// Return of the running episode so far.
    pub episode_return: f64,
    /// Env steps taken (the schedule's t).
    pub env_steps: u64,
    /// Reset stream.
    pub reset_rng: Rng,
    /// Exploration stream.
    pub explore_rng: Rng,
}

/// An environment stepped epsilon-greedily.
#[derive(Debug, Clone)]
pub struct Stepper {
    env: AnyEnv,
    obs: Observation,
    reset_rng: Rng,
    explore_rng: Rng,
    schedule: Schedule,
    steps: u64,
    rejected: u64,
    episode_return: f64,
    /// Scores each step's priority (a setting of the run, not state).
    scorer: Option<Scorer>,
}

impl Stepper {
    /// A stepper of env `env` whose reset and exploration streams are number `stream`
    /// under `seed`, its env already reset; an external env cannot be stepped here.
    pub fn new(env: EnvId, schedule: Schedule, seed: u64, stream: u64) -> Result<Self, EnvError> {
        let mut env = AnyEnv::new(env)?;
        let mut reset_rng = seed::rng(seed, Stream::EnvReset, stream);
        let obs = env.reset(&mut reset_rng);
        Ok(Self {
            env,
            obs,
            reset_rng,
            explore_rng: seed::rng(seed, Stream::Explore, stream),
            schedule,
            steps: 0,
            rejected: 0,
            episode_return: 0.0,
            scorer: None,
        })
    }

    /// The same stepper scoring every step's priority with `scorer` (None: no scores,
    /// and no forward pass for an exploring step).
    pub fn scored(mut self, scorer: Option<Scorer>) -> Self {
        self.scorer = scorer;
        self
    }

    /// The same stepper with `steps` env steps already behind its schedule: a slot's new
    /// incarnation continues the schedule where the slot left off.
    pub fn continuing_at(mut self, steps: u64) -> Self {
        self.steps = steps;
        self
    }

    /// A stepper of env `env` continuing from `state`; a state of another env is refused.
    pub fn restore(env: EnvId, schedule: Schedule, state: &StepperState) -> Result<Self, EnvError> {
        let mut env = AnyEnv::new(env)?;
        let obs = env.resume(&state.env_state, state.episode_steps)?;
        Ok(Self {
            env,
            obs,
            reset_rng: state.reset_rng.clone(),
            explore_rng: state.explore_rng.clone(),
            schedule,
            steps: state.env_steps,
            rejected: 0,
            episode_return: state.episode_return,
            scorer: None,
        })
    }

    /// What to save to continue later.
    pub fn state(&self) -> StepperState {
        StepperState {
            env_state: self.env.state().to_vec(),
            episode_steps: self.env.episode_steps(),
            episode_return: self.episode_return,
            env_steps: self.steps,
            reset_rng: self.reset_rng.clone(),
            explore_rng: self.explore_rng.clone(),
        }
    }

    /// Env steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Transitions refused for non-finite values so far.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Epsilon at the next step.
    pub fn epsilon(&self) -> f64 {
        self.schedule.epsilon(self.steps)
    }

    /// The next storable transition, scored if the stepper scores. One with a NaN or
    /// infinite value is counted and dropped, and its episode abandoned (the env is
    /// reset): it never reaches replay. Scoring draws the same random numbers, so the
    /// same network acts the same way with it or without.
    pub fn step(&mut self, net: &QNetwork, acts: &mut Activations) -> Result<Step, EnvError> {
        let dim = self.env.spec().obs_dim;
        for _ in 0..MAX_CONSECUTIVE_REJECTS {
            let epsilon = self.schedule.epsilon(self.steps);
            let Some(scorer) = self.scorer else {
                let action =
                    net.epsilon_greedy(&self.obs[..dim], epsilon, &mut self.explore_rng, acts);
                match self.apply(action, epsilon)? {
                    Some(step) => return Ok(step),
                    None => continue,
                }
            };
            let explored = self.explore(epsilon, net.shape().output() as u32);
            let q = net.q_values(&self.obs[..dim], acts);
            let action = explored.unwrap_or_else(|| argmax(q));
            let q_taken = q[action as usize];
            if let Some(mut step) = self.apply(action, epsilon)? {
                let t = &mut step.transition;
                let q_next: &[f32] = if t.terminated == 0 {
                    net.q_values(&t.next_obs[..dim], acts)
                } else {
                    &[]
                };
                scorer.assign(t, q_taken, q_next);
                return Ok(step);
            }
        }
        Err(EnvError::NonFinite(MAX_CONSECUTIVE_REJECTS))
    }

    /// The exploration half of an epsilon-greedy choice at `epsilon`, drawn from this
    /// stepper's stream exactly as [`QNetwork::epsilon_greedy`] draws it: a random
    /// action, or None when the greedy one is to be taken.
    pub(crate) fn explore(&mut self, epsilon: f64, actions: u32) -> Option<u32> {
        explore(&mut self.explore_rng, epsilon, actions)
    }

    /// The observation the next action is chosen in.
    pub(crate) fn observation(&self) -> &[f32] {
        &self.obs[..self.env.spec().obs_dim]
    }

    /// Takes `action` (chosen at `epsilon`); resets the env when the episode ends. None
    /// when the transition had a NaN or infinite value: counted, dropped, and its
    /// episode abandoned.
    pub(crate) fn apply(&mut self, action: u32, epsilon: f64) -> Result<Option<Step>, EnvError> {
        let out = self.env.step(action)?;
        let transition = Transition {
            obs: self.obs,
            next_obs: out.obs,
            action,
            reward: out.reward,
            terminated: u8::from(out.terminated),
            truncated: u8::from(out.truncated),
            ..Transition::default()
        };
        self.steps += 1;
        self.episode_return += f64::from(out.reward);
        let episode = if transition.episode_end() {
            let ended = Episode {
                ret: self.episode_return,
                length: self.env.episode_steps(),
            };
            self.episode_return = 0.0;
            self.obs = self.env.reset(&mut self.reset_rng);
            Some(ended)
        } else {
            self.obs = out.obs;
            None
        };
        if !transition.is_valid(self.env.spec()) {
            self.rejected += 1;
            self.episode_return = 0.0;
            self.obs = self.env.reset(&mut self.reset_rng);
            return Ok(None);
        }
        Ok(Some(Step {
            transition,
            epsilon,
            episode,
        }))
    }

    /// Overwrites the env's physical state (tests use it to force non-finite values).
    pub fn set_env_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.env.set_state(state)
    }

    /// The environment being stepped.
    pub fn env(&self) -> &'static dqn_env::EnvSpec {
        self.env.spec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_nn::NetShape;

    fn net() -> (QNetwork, Activations) {
        let shape = NetShape::for_env(EnvId::CartPole.spec(), &[8]).expect("shape");
        let acts = Activations::new(&shape, 1);
        (
            QNetwork::init(shape, &mut seed::rng(0, Stream::NetInit, 0)),
            acts,
        )
    }

    fn random() -> Schedule {
        "const:1".parse().expect("schedule")
    }

    #[test]
    fn a_non_finite_transition_is_counted_and_never_returned() {
        let (net, mut acts) = net();
        let mut s =
            Stepper::new(EnvId::CartPole, random(), 5, actor_stream(1, 0)).expect("built in");
        s.set_env_state(&[f64::NAN, 0.0, 0.0, 0.0]).expect("length");
        for _ in 0..50 {
            let t = s.step(&net, &mut acts).expect("steps").transition;
            assert!(t.is_valid(s.env()), "{t:?}");
        }
        assert_eq!(s.rejected(), 1);
        s.set_env_state(&[0.0, f64::INFINITY, 0.0, 0.0])
            .expect("length");
        assert!(
            s.step(&net, &mut acts)
                .expect("steps")
                .transition
                .is_valid(s.env())
        );
        assert_eq!(s.rejected(), 2);
    }

    #[test]
    fn a_respawned_actor_does_not_replay_its_predecessor() {
        let (net, acts) = net();
        let run = |generation| -> Vec<Transition> {
            let mut acts = acts.clone();
            let mut s = Stepper::new(EnvId::CartPole, random(), 5, actor_stream(1, generation))
                .expect("built in");
            (0..20)
                .map(|_| s.step(&net, &mut acts).expect("steps").transition)
                .collect()
        };
        assert_eq!(run(0), run(0));
        assert_ne!(run(0), run(1));
    }

    #[test]
    fn episodes_are_counted_and_a_restored_stepper_continues_exactly() {
        let (net, mut acts) = net();
        let mut a = Stepper::new(EnvId::CartPole, random(), 9, 0).expect("built in");
        let mut lengths = 0u64;
        for _ in 0..300 {
            if let Some(e) = a.step(&net, &mut acts).expect("steps").episode {
                assert!(e.length > 0 && (e.ret - f64::from(e.length)).abs() < 1e-9);
                lengths += u64::from(e.length);
            }
        }
        assert!(lengths > 0 && lengths <= 300);
        let mut b = Stepper::restore(EnvId::CartPole, random(), &a.state()).expect("restores");
        assert!(Stepper::restore(EnvId::MountainCar, random(), &a.state()).is_err());
        for _ in 0..100 {
            let (x, y) = (
                a.step(&net, &mut acts).expect("a"),
                b.step(&net, &mut acts).expect("b"),
            );
            assert_eq!(x, y);
        }
        assert_eq!(a.steps(), 400);
    }
}
