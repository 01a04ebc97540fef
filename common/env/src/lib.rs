//! Gymnasium's classic-control environments, ported bit for bit: CartPole-v1, Acrobot-v1
//! and MountainCar-v0, each wrapped in its `TimeLimit`.
//!
//! Each env's physics is a [`Dynamics`]: a pure function of an f64 state and an action,
//! written in Gymnasium's evaluation order because floating-point results depend on it.
//! [`Episodic`] adds what every env shares (the time limit, terminated versus truncated,
//! refusing a step after the end), and [`AnyEnv`] picks one of them at run time without
//! dynamic dispatch on the hot path. [`EnvId::External`] names an env only actors step
//! (e.g. a Python actor's Gymnasium env): the learner knows its sizes, not its physics.
//! [`EnvId::Synthetic`] is this crate's env of any observation width ([`synthetic`]),
//! for throughput work: Rust actors step it, the learner does not.

pub mod acrobot;
pub mod cartpole;
pub mod mountaincar;
pub mod synthetic;

use std::fmt;
use std::str::FromStr;

/// Observation slots every transition carries; an env uses the first
/// [`EnvSpec::obs_dim`] of them and the rest stay 0. Six is Acrobot's observation, and
/// makes a transition exactly 64 bytes.
pub const MAX_OBS_DIM: usize = 6;

/// The observation the agent sees, rounded to f32 as Gymnasium does, zero-padded.
pub type Observation = [f32; MAX_OBS_DIM];

/// Most observation values a run's transitions may carry: an external env (a Python
/// actor's Gymnasium env) may be this wide; the built-in envs use at most
/// [`MAX_OBS_DIM`].
pub const MAX_OBS_WIDTH: usize = 4096;

/// The environments this crate implements.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum EnvId {
    /// CartPole-v1: balance a pole on a cart (dense reward, threshold 475).
    #[default]
    CartPole,
    /// Acrobot-v1: swing a two-link pendulum's tip above a line (sparse, threshold -100).
    Acrobot,
    /// MountainCar-v0: drive an underpowered car up a hill (sparse, threshold -110).
    MountainCar,
    /// An env this crate cannot step, of the given sizes: only actors that bring their own
    /// env (Python actors) feed such a run, and no return counts as solved.
    External {
        /// Length of the observation (1 to [`MAX_OBS_WIDTH`]).
        obs_dim: u32,
        /// Number of discrete actions (2 to [`MAX_EXTERNAL_ACTIONS`]).
        num_actions: u32,
    },
    /// [`synthetic::Synthetic`]: cheap dynamics, `obs_dim` observation values, 2
    /// actions; Rust actors step it, and no return counts as solved.
    Synthetic {
        /// Length of the observation (1 to [`MAX_OBS_WIDTH`]).
        obs_dim: u32,
    },
}

/// Most actions an external env may have.
pub const MAX_EXTERNAL_ACTIONS: u32 = 256;

/// The wire code of [`EnvId::External`].
const EXTERNAL_CODE: u32 = 100;
/// The wire code of [`EnvId::Synthetic`].
const SYNTHETIC_CODE: u32 = 101;

impl EnvId {
    /// Every environment this crate steps, in the order of their wire codes.
    pub const ALL: [EnvId; 3] = [EnvId::CartPole, EnvId::Acrobot, EnvId::MountainCar];

    /// An external env of `obs_dim` observations and `num_actions` actions, if those fit
    /// a transition and a network head.
    pub fn external(obs_dim: u32, num_actions: u32) -> Result<Self, ExternalSizeError> {
        if !(1..=MAX_OBS_WIDTH as u32).contains(&obs_dim)
            || !(2..=MAX_EXTERNAL_ACTIONS).contains(&num_actions)
        {
            return Err(ExternalSizeError {
                obs_dim,
                num_actions,
            });
        }
        Ok(Self::External {
            obs_dim,
            num_actions,
        })
    }

    /// A synthetic env of `obs_dim` observation values, if that fits a transition.
    pub fn synthetic(obs_dim: u32) -> Result<Self, SyntheticWidthError> {
        if !(1..=MAX_OBS_WIDTH as u32).contains(&obs_dim) {
            return Err(SyntheticWidthError(obs_dim));
        }
        Ok(Self::Synthetic { obs_dim })
    }

    /// True for an env only actors step.
    pub fn is_external(self) -> bool {
        matches!(self, EnvId::External { .. })
    }

    /// True for one of [`EnvId::ALL`]: an env the learner steps itself (to evaluate, in
    /// the sync engine), Gymnasium's physics bit for bit.
    pub fn is_builtin(self) -> bool {
        Self::ALL.contains(&self)
    }

    /// What the environment is and its limits.
    pub fn spec(self) -> EnvSpec {
        match self {
            EnvId::CartPole => cartpole::SPEC,
            EnvId::Acrobot => acrobot::SPEC,
            EnvId::MountainCar => mountaincar::SPEC,
            EnvId::External {
                obs_dim,
                num_actions,
            } => EnvSpec {
                id: self,
                gym_id: "external",
                obs_dim: obs_dim as usize,
                num_actions: num_actions as usize,
                reward_threshold: f64::INFINITY,
                max_episode_steps: u32::MAX,
            },
            EnvId::Synthetic { obs_dim } => EnvSpec {
                id: self,
                gym_id: "synthetic",
                obs_dim: obs_dim as usize,
                num_actions: synthetic::ACTIONS as usize,
                reward_threshold: f64::INFINITY,
                max_episode_steps: synthetic::EPISODE_STEPS,
            },
        }
    }

    /// The name used on the command line and in config files.
    pub fn name(self) -> &'static str {
        match self {
            EnvId::CartPole => "cartpole",
            EnvId::Acrobot => "acrobot",
            EnvId::MountainCar => "mountaincar",
            EnvId::External { .. } => "external",
            EnvId::Synthetic { .. } => "synthetic",
        }
    }

    /// The number this env has on the wire (its sizes travel beside it).
    pub fn code(self) -> u32 {
        match self {
            EnvId::CartPole => 1,
            EnvId::Acrobot => 2,
            EnvId::MountainCar => 3,
            EnvId::External { .. } => EXTERNAL_CODE,
            EnvId::Synthetic { .. } => SYNTHETIC_CODE,
        }
    }

    /// The env a wire code and sizes name, if any (a built-in env's sizes must be its
    /// own).
    pub fn of_wire(code: u32, obs_dim: u32, num_actions: u32) -> Option<Self> {
        let env = if code == EXTERNAL_CODE {
            Self::external(obs_dim, num_actions).ok()?
        } else if code == SYNTHETIC_CODE {
            Self::synthetic(obs_dim).ok()?
        } else {
            Self::ALL.into_iter().find(|e| e.code() == code)?
        };
        let spec = env.spec();
        (spec.obs_dim == obs_dim as usize && spec.num_actions == num_actions as usize)
            .then_some(env)
    }

    /// Whether a run on this env takes an actor stepping `actor`: a built-in env takes
    /// only itself; an external env takes any env of its sizes (the one rule of both
    /// sides of the wire, for Rust and Python actors alike).
    pub fn admits(self, actor: EnvId) -> bool {
        let (run, theirs) = (self.spec(), actor.spec());
        match self {
            EnvId::External { .. } => {
                run.obs_dim == theirs.obs_dim && run.num_actions == theirs.num_actions
            }
            builtin => builtin == actor,
        }
    }
}

impl fmt::Display for EnvId {
    /// The name, and a synthetic env's width (`synthetic:64`): what `--env` parses.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EnvId::Synthetic { obs_dim } => write!(f, "synthetic:{obs_dim}"),
            other => f.write_str(other.name()),
        }
    }
}

/// A name that is not one of [`EnvId::ALL`] (nor `external`, nor `synthetic:D`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown environment {0:?}: expected cartpole, acrobot, mountaincar, external or synthetic:D (D observation values, 1 to {MAX_OBS_WIDTH})"
)]
pub struct UnknownEnv(pub String);

/// External env sizes that do not fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "an external env needs 1 to {MAX_OBS_WIDTH} observation values and 2 to {MAX_EXTERNAL_ACTIONS} actions, got {obs_dim} and {num_actions}"
)]
pub struct ExternalSizeError {
    /// The observation length given.
    pub obs_dim: u32,
    /// The number of actions given.
    pub num_actions: u32,
}

/// A synthetic env's width that does not fit a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a synthetic env has 1 to {MAX_OBS_WIDTH} observation values, got {0}")]
pub struct SyntheticWidthError(pub u32);

impl FromStr for EnvId {
    type Err = UnknownEnv;

    /// A built-in env by name; `synthetic:D` to a synthetic env of width D; `external`
    /// to an external env with no sizes yet (0 and 0), which [`EnvId::external`] must
    /// complete.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(dim) = s.strip_prefix("synthetic:") {
            return dim
                .parse()
                .ok()
                .and_then(|d| Self::synthetic(d).ok())
                .ok_or_else(|| UnknownEnv(s.to_string()));
        }
        if s == "external" {
            return Ok(Self::External {
                obs_dim: 0,
                num_actions: 0,
            });
        }
        Self::ALL
            .into_iter()
            .find(|e| e.name() == s)
            .ok_or_else(|| UnknownEnv(s.to_string()))
    }
}

/// What an environment is: its sizes, its time limit and when it counts as solved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvSpec {
    /// Which env.
    pub id: EnvId,
    /// Gymnasium's id, e.g. `CartPole-v1`.
    pub gym_id: &'static str,
    /// Length of the observation (at most [`MAX_OBS_DIM`] for a built-in env, at most
    /// [`MAX_OBS_WIDTH`] for an external one).
    pub obs_dim: usize,
    /// Number of discrete actions.
    pub num_actions: usize,
    /// Gymnasium's `reward_threshold`: a mean return at or above it counts as solved.
    pub reward_threshold: f64,
    /// Steps after which `TimeLimit` truncates an episode.
    pub max_episode_steps: u32,
}

/// What one step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Observation after the step.
    pub obs: Observation,
    /// Reward of the step.
    pub reward: f32,
    /// The episode reached a terminal state: the next state has no value.
    pub terminated: bool,
    /// The time limit was reached: the next state still has a value (bootstrap from it).
    pub truncated: bool,
}

/// Errors a caller of an environment can see.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvError {
    /// `step` was called after the episode terminated or was truncated, without a reset.
    #[error("step called after the episode ended ({0}); call reset first")]
    EpisodeOver(&'static str),
    /// `step` was given an action the env does not have.
    #[error("invalid action {action}: {env} has actions 0..{count}")]
    InvalidAction {
        /// The action given.
        action: u32,
        /// Gymnasium's id of the env.
        env: &'static str,
        /// Its number of actions.
        count: usize,
    },
    /// `step` was called before the first reset.
    #[error("step called before reset")]
    NotReset,
    /// A state of the wrong length was given (e.g. a checkpoint of another env).
    #[error("{env} has a state of {expected} values, got {got}")]
    StateLength {
        /// Gymnasium's id of the env.
        env: &'static str,
        /// Its state length.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// Steps kept producing NaN or infinite values, even from fresh resets.
    #[error("{0} transitions in a row had non-finite values")]
    NonFinite(u32),
    /// The env is external (only actors that bring it can step it) or synthetic (only
    /// Rust actors step it, not the learner).
    #[error(
        "an external env is stepped by the actors that bring it, and a synthetic env by Rust actors, not by the learner"
    )]
    External,
}

/// One environment's physics, with no episode bookkeeping: pure functions of the state.
pub trait Dynamics {
    /// What the environment is.
    const SPEC: EnvSpec;
    /// The f64 physical state, as Gymnasium keeps it.
    type State: Copy + Default + fmt::Debug + PartialEq + AsRef<[f64]> + AsMut<[f64]>;

    /// A reset state, drawn as Gymnasium's `reset` draws it.
    fn initial_state<R: rand::Rng + ?Sized>(rng: &mut R) -> Self::State;

    /// The state after applying `action`, or None when the env has no such action.
    fn step(state: &Self::State, action: u32) -> Option<Self::State>;

    /// True when `state` is terminal.
    fn terminated(state: &Self::State) -> bool;

    /// The reward of the step that reached `state`.
    fn reward(state: &Self::State, terminated: bool) -> f32;

    /// The observation of `state`.
    fn observe(state: &Self::State) -> Observation;
}

/// An environment the agent steps: Gymnasium's `reset`/`step` with its time limit.
pub trait Env {
    /// What the environment is.
    fn spec(&self) -> &'static EnvSpec;

    /// Starts an episode from a state drawn from `rng`.
    fn reset<R: rand::Rng + ?Sized>(&mut self, rng: &mut R) -> Observation;

    /// Applies `action` for one time step.
    fn step(&mut self, action: u32) -> Result<StepOutcome, EnvError>;

    /// Starts an episode from the given state (replaying recorded trajectories).
    fn reset_to(&mut self, state: &[f64]) -> Result<Observation, EnvError>;

    /// Continues a running episode from `state` with `steps` already taken (a
    /// checkpoint's environment, restored).
    fn resume(&mut self, state: &[f64], steps: u32) -> Result<Observation, EnvError>;

    /// Overwrites the physical state without touching the step counter or the phase.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError>;

    /// The current f64 state.
    fn state(&self) -> &[f64];

    /// The current observation.
    fn observation(&self) -> Observation;

    /// Steps taken in the current episode.
    fn episode_steps(&self) -> u32;
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    NeedsReset,
    Running,
    Terminated,
    Truncated,
}

/// A [`Dynamics`] with Gymnasium's episode rules: reset before the first step, no step
/// after the end, truncation at the time limit, termination checked on the f64 state.
#[derive(Debug, Clone)]
pub struct Episodic<D: Dynamics> {
    state: D::State,
    steps: u32,
    phase: Phase,
}

impl<D: Dynamics> Default for Episodic<D> {
    fn default() -> Self {
        Self::new()
    }
}

impl<D: Dynamics> Episodic<D> {
    /// A new environment that must be reset before it is stepped.
    pub fn new() -> Self {
        Self {
            state: D::State::default(),
            steps: 0,
            phase: Phase::NeedsReset,
        }
    }

    /// Starts an episode from a typed state.
    pub fn start(&mut self, state: D::State) -> Observation {
        self.state = state;
        self.steps = 0;
        self.phase = Phase::Running;
        D::observe(&state)
    }

    fn typed(state: &[f64]) -> Result<D::State, EnvError> {
        let mut typed = D::State::default();
        if typed.as_ref().len() != state.len() {
            return Err(EnvError::StateLength {
                env: D::SPEC.gym_id,
                expected: typed.as_ref().len(),
                got: state.len(),
            });
        }
        typed.as_mut().copy_from_slice(state);
        Ok(typed)
    }
}

impl<D: Dynamics> Env for Episodic<D> {
    fn spec(&self) -> &'static EnvSpec {
        &D::SPEC
    }

    fn reset<R: rand::Rng + ?Sized>(&mut self, rng: &mut R) -> Observation {
        self.start(D::initial_state(rng))
    }

    #[inline]
    fn step(&mut self, action: u32) -> Result<StepOutcome, EnvError> {
        match self.phase {
            Phase::Running => {}
            Phase::NeedsReset => return Err(EnvError::NotReset),
            Phase::Terminated => return Err(EnvError::EpisodeOver("terminated")),
            Phase::Truncated => return Err(EnvError::EpisodeOver("truncated")),
        }
        self.state = D::step(&self.state, action).ok_or(EnvError::InvalidAction {
            action,
            env: D::SPEC.gym_id,
            count: D::SPEC.num_actions,
        })?;
        self.steps += 1;
        let terminated = D::terminated(&self.state);
        let truncated = self.steps >= D::SPEC.max_episode_steps;
        self.phase = if terminated {
            Phase::Terminated
        } else if truncated {
            Phase::Truncated
        } else {
            Phase::Running
        };
        Ok(StepOutcome {
            obs: D::observe(&self.state),
            reward: D::reward(&self.state, terminated),
            terminated,
            truncated,
        })
    }

    fn reset_to(&mut self, state: &[f64]) -> Result<Observation, EnvError> {
        Ok(self.start(Self::typed(state)?))
    }

    fn resume(&mut self, state: &[f64], steps: u32) -> Result<Observation, EnvError> {
        let obs = self.reset_to(state)?;
        self.steps = steps;
        Ok(obs)
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.state = Self::typed(state)?;
        Ok(())
    }

    fn state(&self) -> &[f64] {
        self.state.as_ref()
    }

    fn observation(&self) -> Observation {
        D::observe(&self.state)
    }

    fn episode_steps(&self) -> u32 {
        self.steps
    }
}

/// CartPole-v1 with its 500-step limit.
pub type CartPole = Episodic<cartpole::CartPoleV1>;
/// Acrobot-v1 with its 500-step limit.
pub type Acrobot = Episodic<acrobot::AcrobotV1>;
/// MountainCar-v0 with its 200-step limit.
pub type MountainCar = Episodic<mountaincar::MountainCarV0>;

/// One of the environments, chosen at run time.
#[derive(Debug, Clone)]
pub enum AnyEnv {
    /// CartPole-v1.
    CartPole(CartPole),
    /// Acrobot-v1.
    Acrobot(Acrobot),
    /// MountainCar-v0.
    MountainCar(MountainCar),
}

impl AnyEnv {
    /// A new environment of kind `id`, to be reset before it is stepped.
    pub fn new(id: EnvId) -> Result<Self, EnvError> {
        Ok(match id {
            EnvId::CartPole => Self::CartPole(CartPole::new()),
            EnvId::Acrobot => Self::Acrobot(Acrobot::new()),
            EnvId::MountainCar => Self::MountainCar(MountainCar::new()),
            EnvId::External { .. } | EnvId::Synthetic { .. } => return Err(EnvError::External),
        })
    }
}

/// Calls the same method on whichever env is inside.
macro_rules! each {
    ($self:expr, $env:ident => $call:expr) => {
        match $self {
            AnyEnv::CartPole($env) => $call,
            AnyEnv::Acrobot($env) => $call,
            AnyEnv::MountainCar($env) => $call,
        }
    };
}

impl Env for AnyEnv {
    fn spec(&self) -> &'static EnvSpec {
        each!(self, e => e.spec())
    }

    fn reset<R: rand::Rng + ?Sized>(&mut self, rng: &mut R) -> Observation {
        each!(self, e => e.reset(rng))
    }

    #[inline]
    fn step(&mut self, action: u32) -> Result<StepOutcome, EnvError> {
        each!(self, e => e.step(action))
    }

    fn reset_to(&mut self, state: &[f64]) -> Result<Observation, EnvError> {
        each!(self, e => e.reset_to(state))
    }

    fn resume(&mut self, state: &[f64], steps: u32) -> Result<Observation, EnvError> {
        each!(self, e => e.resume(state, steps))
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        each!(self, e => e.set_state(state))
    }

    fn state(&self) -> &[f64] {
        each!(self, e => e.state())
    }

    fn observation(&self) -> Observation {
        each!(self, e => e.observation())
    }

    fn episode_steps(&self) -> u32 {
        each!(self, e => e.episode_steps())
    }
}

/// `values` rounded to f32 into the first slots of an observation, the rest 0.
#[inline]
pub(crate) fn observation_of(values: &[f64]) -> Observation {
    let mut obs = [0.0; MAX_OBS_DIM];
    for (o, v) in obs.iter_mut().zip(values) {
        *o = *v as f32;
    }
    obs
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;

    #[test]
    fn a_builtin_run_admits_itself_and_an_external_run_any_env_of_its_sizes() {
        let ext = |d, a| EnvId::external(d, a).expect("sizes");
        assert!(EnvId::MountainCar.admits(EnvId::MountainCar));
        assert!(!EnvId::MountainCar.admits(ext(2, 3)));
        assert!(!EnvId::CartPole.admits(EnvId::Acrobot));
        assert!(ext(2, 3).admits(EnvId::MountainCar));
        assert!(ext(2, 3).admits(ext(2, 3)));
        assert!(!ext(2, 3).admits(EnvId::CartPole));
        assert!(ext(4, 2).admits(EnvId::CartPole));
    }

    #[test]
    fn names_and_codes_round_trip_and_specs_fit_a_transition() {
        for id in EnvId::ALL {
            assert_eq!(id.name().parse::<EnvId>(), Ok(id));
            let spec = id.spec();
            let (d, a) = (spec.obs_dim as u32, spec.num_actions as u32);
            assert_eq!(EnvId::of_wire(id.code(), d, a), Some(id));
            assert_eq!(EnvId::of_wire(id.code(), d + 1, a), None);
            assert_eq!(spec.id, id);
            assert!(spec.obs_dim <= MAX_OBS_DIM);
            assert_eq!(*AnyEnv::new(id).expect("built in").spec(), spec);
        }
        assert!("pendulum".parse::<EnvId>().is_err());
        assert_eq!(EnvId::of_wire(0, 4, 2), None);
    }

    #[test]
    fn external_envs_have_sizes_that_fit_and_cannot_be_stepped_here() {
        let ext = EnvId::external(6, 3).expect("fits");
        assert_eq!((ext.spec().obs_dim, ext.spec().num_actions), (6, 3));
        assert_eq!(EnvId::of_wire(ext.code(), 6, 3), Some(ext));
        assert!(ext.is_external() && !EnvId::CartPole.is_external());
        assert!(matches!(AnyEnv::new(ext), Err(EnvError::External)));
        let widest = EnvId::external(MAX_OBS_WIDTH as u32, 4).expect("fits");
        assert_eq!(widest.spec().obs_dim, MAX_OBS_WIDTH);
        for (d, a) in [(0, 2), (4097, 2), (4, 1), (4, 257), (u32::MAX, u32::MAX)] {
            assert!(EnvId::external(d, a).is_err(), "{d} {a}");
            assert_eq!(EnvId::of_wire(ext.code(), d, a), None);
        }
        assert!(matches!(
            "external".parse::<EnvId>(),
            Ok(EnvId::External { .. })
        ));
    }

    #[test]
    fn synthetic_envs_parse_with_their_width_and_round_trip_through_name_and_wire() {
        for d in [1, 8, 128, MAX_OBS_WIDTH as u32] {
            let env: EnvId = format!("synthetic:{d}").parse().expect("fits");
            assert_eq!(env, EnvId::Synthetic { obs_dim: d });
            assert_eq!(env.to_string().parse::<EnvId>(), Ok(env));
            let spec = env.spec();
            assert_eq!((spec.obs_dim, spec.num_actions), (d as usize, 2));
            assert_eq!(EnvId::of_wire(env.code(), d, 2), Some(env));
            assert_eq!(EnvId::of_wire(env.code(), d, 3), None);
            assert!(env.admits(env) && !env.is_builtin() && !env.is_external());
            assert!(!env.admits(EnvId::synthetic(d % 4096 + 1).expect("fits")));
            assert!(matches!(AnyEnv::new(env), Err(EnvError::External)));
        }
        for bad in [
            "synthetic:0",
            "synthetic:4097",
            "synthetic:",
            "synthetic:x",
            "synthetic:-1",
        ] {
            let err = bad.parse::<EnvId>().expect_err(bad);
            assert!(err.to_string().contains("synthetic:D"), "{err}");
        }
        assert!(EnvId::ALL.iter().all(|e| e.is_builtin()));
    }

    #[test]
    fn every_env_obeys_the_episode_rules() {
        for id in EnvId::ALL {
            let spec = id.spec();
            let mut env = AnyEnv::new(id).expect("built in");
            assert_eq!(env.step(0), Err(EnvError::NotReset));
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
            let obs = env.reset(&mut rng);
            assert!(obs[spec.obs_dim..].iter().all(|&v| v == 0.0));
            assert!(matches!(
                env.step(spec.num_actions as u32),
                Err(EnvError::InvalidAction { .. })
            ));
            let mut steps = 0u32;
            let end = loop {
                let out = env.step(steps % spec.num_actions as u32).expect("running");
                steps += 1;
                if out.terminated || out.truncated {
                    break out;
                }
            };
            assert!(steps <= spec.max_episode_steps);
            assert_eq!(end.truncated, steps == spec.max_episode_steps);
            assert!(matches!(env.step(0), Err(EnvError::EpisodeOver(_))));
            let wrong = vec![0.0; env.state().len() + 1];
            assert!(matches!(
                env.reset_to(&wrong),
                Err(EnvError::StateLength { .. })
            ));
        }
    }
}
