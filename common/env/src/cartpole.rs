//! CartPole-v1, a bit-for-bit port of Gymnasium 1.4.0's `CartPoleEnv` (its `TimeLimit`
//! comes from [`super::Episodic`]).
//!
//! The state is f64 and the observation is the state rounded to f32, exactly as Gymnasium
//! does. Every constant is written the way Gymnasium computes it, and the dynamics keep
//! Gymnasium's evaluation order, because floating-point results depend on both.

use super::{Dynamics, EnvId, EnvSpec, Observation, observation_of};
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

/// CartPole-v1's sizes, limit and threshold.
pub const SPEC: EnvSpec = EnvSpec {
    id: EnvId::CartPole,
    gym_id: "CartPole-v1",
    obs_dim: OBS_DIM,
    num_actions: NUM_ACTIONS,
    reward_threshold: 475.0,
    max_episode_steps: MAX_EPISODE_STEPS,
};

/// The physical state `[x, x_dot, theta, theta_dot]`, in f64 as Gymnasium keeps it.
pub type State = [f64; 4];

/// CartPole-v1's physics.
#[derive(Debug, Clone, Copy, Default)]
pub struct CartPoleV1;

impl Dynamics for CartPoleV1 {
    const SPEC: EnvSpec = SPEC;
    type State = State;

    /// Uniform on (-0.05, 0.05)^4.
    fn initial_state<R: rand::Rng + ?Sized>(rng: &mut R) -> State {
        let mut state = [0.0; 4];
        for s in &mut state {
            *s = rng.random_range(-RESET_BOUND..RESET_BOUND);
        }
        state
    }

    #[inline]
    fn step(state: &State, action: u32) -> Option<State> {
        let force = match action {
            0 => -FORCE_MAG,
            1 => FORCE_MAG,
            _ => return None,
        };
        Some(dynamics(*state, force))
    }

    #[inline]
    fn terminated(state: &State) -> bool {
        let [x, _, theta, _] = *state;
        // Gymnasium's exact comparisons; `!range.contains()` would also end on a NaN state.
        #[allow(clippy::manual_range_contains)]
        let out = x < -X_THRESHOLD
            || x > X_THRESHOLD
            || theta < -THETA_THRESHOLD_RADIANS
            || theta > THETA_THRESHOLD_RADIANS;
        out
    }

    /// 1.0 on every step, including the terminating one.
    #[inline]
    fn reward(_: &State, _: bool) -> f32 {
        1.0
    }

    /// `np.array(state, dtype=float32)`.
    #[inline]
    fn observe(state: &State) -> Observation {
        observation_of(state)
    }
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
    use crate::{CartPole, Env, EnvError};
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
        assert_eq!(env.step(0), Err(EnvError::NotReset));
        env.start([0.0, 0.0, 0.2, 5.0]);
        let out = env.step(1).expect("running");
        assert!(out.terminated && !out.truncated);
        assert_eq!(env.step(1), Err(EnvError::EpisodeOver("terminated")));
        env.start([0.0; 4]);
        assert!(matches!(
            env.step(2),
            Err(EnvError::InvalidAction { action: 2, .. })
        ));
    }

    #[test]
    fn truncates_on_the_500th_step_apart_from_termination() {
        let mut env = CartPole::new();
        env.start([0.0; 4]);
        for i in 1..=MAX_EPISODE_STEPS {
            // Keep the pole up: hold the state at zero so only the limit can end it.
            env.set_state(&[0.0; 4]).expect("length");
            let out = env.step(i % 2).expect("running");
            assert!(!out.terminated);
            assert_eq!(out.truncated, i == MAX_EPISODE_STEPS);
        }
        assert_eq!(env.step(0), Err(EnvError::EpisodeOver("truncated")));
    }
}
