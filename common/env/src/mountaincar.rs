//! MountainCar-v0, a bit-for-bit port of Gymnasium 1.4.0's `MountainCarEnv` (its
//! `TimeLimit(200)` comes from [`super::Episodic`]).

use super::{Dynamics, EnvId, EnvSpec, Observation, observation_of};
use rand::RngExt;

/// Leftmost position (the wall).
pub const MIN_POSITION: f64 = -1.2;
/// Rightmost position.
pub const MAX_POSITION: f64 = 0.6;
/// Bound of the velocity.
pub const MAX_SPEED: f64 = 0.07;
/// Position at or beyond which the car has reached the flag.
pub const GOAL_POSITION: f64 = 0.5;
/// Velocity the car must have at the goal (Gymnasium's default 0).
pub const GOAL_VELOCITY: f64 = 0.0;
/// Acceleration of a push.
pub const FORCE: f64 = 0.001;
/// Gravity along the slope's `cos(3 x)`.
pub const GRAVITY: f64 = 0.0025;
/// Interval the reset position is drawn from.
pub const RESET_POSITION: (f64, f64) = (-0.6, -0.4);

/// MountainCar-v0's sizes, limit and threshold.
pub const SPEC: EnvSpec = EnvSpec {
    id: EnvId::MountainCar,
    gym_id: "MountainCar-v0",
    obs_dim: 2,
    num_actions: 3,
    reward_threshold: -110.0,
    max_episode_steps: 200,
};

/// `[position, velocity]` in f64.
pub type State = [f64; 2];

/// MountainCar-v0's physics.
#[derive(Debug, Clone, Copy, Default)]
pub struct MountainCarV0;

impl Dynamics for MountainCarV0 {
    const SPEC: EnvSpec = SPEC;
    type State = State;

    /// Position uniform on (-0.6, -0.4), at rest.
    fn initial_state<R: rand::Rng + ?Sized>(rng: &mut R) -> State {
        [rng.random_range(RESET_POSITION.0..RESET_POSITION.1), 0.0]
    }

    fn step(state: &State, action: u32) -> Option<State> {
        if action > 2 {
            return None;
        }
        let [mut position, mut velocity] = *state;
        let push = (f64::from(action) - 1.0) * FORCE;
        velocity += push + (3.0 * position).cos() * (-GRAVITY);
        velocity = clip(velocity, -MAX_SPEED, MAX_SPEED);
        position += velocity;
        position = clip(position, MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        Some([position, velocity])
    }

    fn terminated(&[position, velocity]: &State) -> bool {
        position >= GOAL_POSITION && velocity >= GOAL_VELOCITY
    }

    /// -1 on every step.
    fn reward(_: &State, _: bool) -> f32 {
        -1.0
    }

    /// `np.array(state, dtype=float32)`.
    fn observe(state: &State) -> Observation {
        observation_of(state)
    }
}

/// `np.clip(x, lo, hi)`: `min(max(x, lo), hi)`.
fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Env, MountainCar};

    #[test]
    fn the_wall_stops_the_car_and_pushing_right_from_the_valley_is_not_enough() {
        let mut env = MountainCar::new();
        env.start([MIN_POSITION + 0.01, -MAX_SPEED]);
        env.step(0).expect("running");
        assert_eq!(env.state(), &[MIN_POSITION, 0.0]);
        env.start([-0.5, 0.0]);
        let mut steps = 0;
        while !env.step(2).expect("running").truncated {
            steps += 1;
        }
        assert_eq!(steps + 1, SPEC.max_episode_steps);
        assert!(env.state()[0] < GOAL_POSITION);
    }
}
