//! CartPole-v1, a bit-for-bit port of Gymnasium 1.4.0's `CartPoleEnv` wrapped in its
//! `TimeLimit(500)`.
//!
//! The state is f64 and the observation is the state rounded to f32, exactly as Gymnasium
//! does. Every constant is written the way Gymnasium computes it, and the dynamics keep
//! Gymnasium's evaluation order, because floating-point results depend on both.

use rand::RngExt;
use std::f64::consts::PI;

/// Gravitational acceleration (m/s^2).
pub const GRAVITY: f64 = 9.8;
/// Mass of the cart (kg).
pub const MASS_CART: f64 = 1.0;
/// Mass of the pole (kg).
pub const MASS_POLE: f64 = 0.1;
/// `masspole + masscart`, in Gymnasium's order of addition.
pub const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length (m).
pub const HALF_LENGTH: f64 = 0.5;
/// `masspole * length`.
pub const POLE_MASS_LENGTH: f64 = MASS_POLE * HALF_LENGTH;
/// Magnitude of the force applied by either action (N).
pub const FORCE_MAG: f64 = 10.0;
/// Seconds between state updates.
pub const TAU: f64 = 0.02;
/// Pole angle beyond which the episode terminates: `12 * 2 * pi / 360`, which is one ulp
/// smaller than `12f64.to_radians()`.
pub const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * PI / 360.0;
/// Cart position beyond which the episode terminates (m).
pub const X_THRESHOLD: f64 = 2.4;
/// Steps after which `TimeLimit` truncates an episode.
pub const MAX_EPISODE_STEPS: u32 = 500;
/// Number of discrete actions: 0 pushes left, 1 pushes right.
pub const NUM_ACTIONS: usize = 2;
/// Length of the observation vector.
pub const OBS_DIM: usize = 4;
/// Half-width of the uniform interval the reset state is drawn from.
pub const RESET_BOUND: f64 = 0.05;

/// The physical state `[x, x_dot, theta, theta_dot]`, in f64 as Gymnasium keeps it.
pub type State = [f64; 4];
/// The observation the agent sees: the state rounded to f32.
pub type Observation = [f32; OBS_DIM];

/// What one call to [`CartPole::step`] returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Observation after the step.
    pub obs: Observation,
    /// Always 1.0, including on the terminating step.
    pub reward: f32,
    /// The pole fell or the cart left the track: the next state has no value.
    pub terminated: bool,
    /// The time limit was reached: the next state still has a value (bootstrap from it).
    pub truncated: bool,
}

/// Errors a caller of [`CartPole`] can see.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CartPoleError {
    /// `step` was called after the episode terminated or was truncated, without a reset.
    #[error("step called after the episode ended ({0}); call reset first")]
    EpisodeOver(&'static str),
    /// `step` was given an action other than 0 or 1.
    #[error("invalid action {0}: CartPole-v1 has actions 0 (left) and 1 (right)")]
    InvalidAction(u32),
    /// `step` was called before the first reset.
    #[error("step called before reset")]
    NotReset,
    /// Steps kept producing NaN or infinite values, even from fresh resets.
    #[error("{0} transitions in a row had non-finite values")]
    NonFinite(u32),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    NeedsReset,
    Running,
    Terminated,
    Truncated,
}

/// One CartPole-v1 environment with Gymnasium's time limit.
#[derive(Debug, Clone)]
pub struct CartPole {
    state: State,
    steps: u32,
    phase: Phase,
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPole {
    /// A new environment that must be reset before it is stepped.
    pub fn new() -> Self {
        Self {
            state: [0.0; 4],
            steps: 0,
            phase: Phase::NeedsReset,
        }
    }

    /// Starts an episode from a state drawn uniformly from (-0.05, 0.05)^4.
    pub fn reset<R: rand::Rng + ?Sized>(&mut self, rng: &mut R) -> Observation {
        let mut state = [0.0; 4];
        for s in &mut state {
            *s = rng.random_range(-RESET_BOUND..RESET_BOUND);
        }
        self.reset_to(state)
    }

    /// Starts an episode from the given state (used to replay recorded trajectories).
    pub fn reset_to(&mut self, state: State) -> Observation {
        self.state = state;
        self.steps = 0;
        self.phase = Phase::Running;
        observe(&state)
    }

    /// Continues a running episode from `state` with `steps` already taken (a checkpoint's
    /// environment, restored).
    pub fn resume(&mut self, state: State, steps: u32) -> Observation {
        let obs = self.reset_to(state);
        self.steps = steps;
        obs
    }

    /// Overwrites the physical state without touching the step counter or the episode phase.
    pub fn set_state(&mut self, state: State) {
        self.state = state;
    }

    /// The current f64 state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The current observation.
    pub fn observation(&self) -> Observation {
        observe(&self.state)
    }

    /// Steps taken in the current episode.
    pub fn episode_steps(&self) -> u32 {
        self.steps
    }

    /// Applies `action` (0 = left, 1 = right) for one time step of explicit Euler.
    #[inline]
    pub fn step(&mut self, action: u32) -> Result<StepOutcome, CartPoleError> {
        match self.phase {
            Phase::Running => {}
            Phase::NeedsReset => return Err(CartPoleError::NotReset),
            Phase::Terminated => return Err(CartPoleError::EpisodeOver("terminated")),
            Phase::Truncated => return Err(CartPoleError::EpisodeOver("truncated")),
        }
        let force = match action {
            0 => -FORCE_MAG,
            1 => FORCE_MAG,
            other => return Err(CartPoleError::InvalidAction(other)),
        };
        self.state = dynamics(self.state, force);
        self.steps += 1;
        let [x, _, theta, _] = self.state;
        // Gymnasium's exact comparisons; `!range.contains()` would also end on a NaN state.
        #[allow(clippy::manual_range_contains)]
        let terminated = x < -X_THRESHOLD
            || x > X_THRESHOLD
            || theta < -THETA_THRESHOLD_RADIANS
            || theta > THETA_THRESHOLD_RADIANS;
        let truncated = self.steps >= MAX_EPISODE_STEPS;
        self.phase = if terminated {
            Phase::Terminated
        } else if truncated {
            Phase::Truncated
        } else {
            Phase::Running
        };
        Ok(StepOutcome {
            obs: observe(&self.state),
            reward: 1.0,
            terminated,
            truncated,
        })
    }
}

/// The observation Gymnasium returns: `np.array(state, dtype=float32)`.
#[inline]
fn observe(state: &State) -> Observation {
    state.map(|v| v as f32)
}

/// One explicit-Euler step of the cart-pole equations, in Gymnasium's evaluation order.
#[inline]
fn dynamics(state: State, force: f64) -> State {
    let [x, x_dot, theta, theta_dot] = state;
    let costheta = theta.cos();
    let sintheta = theta.sin();
    let temp = (force + POLE_MASS_LENGTH * (theta_dot * theta_dot) * sintheta) / TOTAL_MASS;
    let thetaacc = (GRAVITY * sintheta - costheta * temp)
        / (HALF_LENGTH * (4.0 / 3.0 - MASS_POLE * (costheta * costheta) / TOTAL_MASS));
    let xacc = temp - POLE_MASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
    [
        x + TAU * x_dot,
        x_dot + TAU * xacc,
        theta + TAU * theta_dot,
        theta_dot + TAU * thetaacc,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;

    #[test]
    fn threshold_is_gymnasiums_not_to_radians() {
        assert_eq!(THETA_THRESHOLD_RADIANS, 0.20943951023931953);
        assert_eq!(
            THETA_THRESHOLD_RADIANS.to_bits() + 1,
            12f64.to_radians().to_bits()
        );
    }

    #[test]
    fn reset_is_inside_bounds_and_seeded() {
        let mut a = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut b = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut env = CartPole::new();
        for _ in 0..1000 {
            let obs = env.reset(&mut a);
            assert!(env.state().iter().all(|v| v.abs() < RESET_BOUND));
            assert_eq!(obs, CartPole::new().reset(&mut b));
        }
    }

    #[test]
    fn stepping_before_reset_or_after_the_end_is_an_error() {
        let mut env = CartPole::new();
        assert_eq!(env.step(0), Err(CartPoleError::NotReset));
        env.reset_to([0.0, 0.0, 0.2, 5.0]);
        let out = env.step(1).expect("running");
        assert!(out.terminated && !out.truncated);
        assert_eq!(env.step(1), Err(CartPoleError::EpisodeOver("terminated")));
        env.reset_to([0.0; 4]);
        assert_eq!(env.step(2), Err(CartPoleError::InvalidAction(2)));
    }

    #[test]
    fn truncates_on_the_500th_step_apart_from_termination() {
        let mut env = CartPole::new();
        env.reset_to([0.0; 4]);
        for i in 1..=MAX_EPISODE_STEPS {
            // Keep the pole up: hold the state at zero so only the limit can end it.
            env.set_state([0.0; 4]);
            let out = env.step(i % 2).expect("running");
            assert!(!out.terminated);
            assert_eq!(out.truncated, i == MAX_EPISODE_STEPS);
        }
        assert_eq!(env.step(0), Err(CartPoleError::EpisodeOver("truncated")));
    }
}
