//! Acrobot-v1, a bit-for-bit port of Gymnasium 1.4.0's `AcrobotEnv` in its default "book"
//! mode (its `TimeLimit(500)` comes from [`super::Episodic`]).
//!
//! The equations, the fourth-order Runge-Kutta step over `[0, dt]`, the wrapping of the
//! angles and the bounding of the velocities follow Gymnasium's operation order exactly;
//! the reset state is drawn in f64 and stored as f32, as Gymnasium casts it.

use super::{Dynamics, EnvId, EnvSpec, Observation, observation_of};
use rand::RngExt;
use std::f64::consts::PI;

/// Seconds integrated per step.
pub const DT: f64 = 0.2;
/// Length of the first link (m).
pub const LINK_LENGTH_1: f64 = 1.0;
/// Mass of the first link (kg).
pub const LINK_MASS_1: f64 = 1.0;
/// Mass of the second link (kg).
pub const LINK_MASS_2: f64 = 1.0;
/// Position of the first link's centre of mass (m).
pub const LINK_COM_POS_1: f64 = 0.5;
/// Position of the second link's centre of mass (m).
pub const LINK_COM_POS_2: f64 = 0.5;
/// Moment of inertia of either link.
pub const LINK_MOI: f64 = 1.0;
/// Gravitational acceleration used by `_dsdt`.
pub const GRAVITY: f64 = 9.8;
/// Bound of the first joint's angular velocity: `4 * pi`.
pub const MAX_VEL_1: f64 = 4.0 * PI;
/// Bound of the second joint's angular velocity: `9 * pi`.
pub const MAX_VEL_2: f64 = 9.0 * PI;
/// Torque of actions 0, 1 and 2.
pub const AVAIL_TORQUE: [f64; 3] = [-1.0, 0.0, 1.0];
/// Half-width of the uniform interval the reset state is drawn from.
pub const RESET_BOUND: f64 = 0.1;

/// Acrobot-v1's sizes, limit and threshold.
pub const SPEC: EnvSpec = EnvSpec {
    id: EnvId::Acrobot,
    gym_id: "Acrobot-v1",
    obs_dim: 6,
    num_actions: 3,
    reward_threshold: -100.0,
    max_episode_steps: 500,
};

/// `[theta1, theta2, dtheta1, dtheta2]` in f64.
pub type State = [f64; 4];

/// Acrobot-v1's physics.
#[derive(Debug, Clone, Copy, Default)]
pub struct AcrobotV1;

impl Dynamics for AcrobotV1 {
    const SPEC: EnvSpec = SPEC;
    type State = State;

    /// Uniform on (-0.1, 0.1)^4, rounded to f32.
    fn initial_state<R: rand::Rng + ?Sized>(rng: &mut R) -> State {
        let mut state = [0.0; 4];
        for s in &mut state {
            *s = f64::from(rng.random_range(-RESET_BOUND..RESET_BOUND) as f32);
        }
        state
    }

    fn step(state: &State, action: u32) -> Option<State> {
        let torque = *AVAIL_TORQUE.get(action as usize)?;
        let [t1, t2, v1, v2] = rk4(state, torque);
        Some([
            wrap(t1, -PI, PI),
            wrap(t2, -PI, PI),
            bound(v1, -MAX_VEL_1, MAX_VEL_1),
            bound(v2, -MAX_VEL_2, MAX_VEL_2),
        ])
    }

    /// The tip is above the line one link length over the pivot.
    fn terminated(s: &State) -> bool {
        -s[0].cos() - (s[1] + s[0]).cos() > 1.0
    }

    /// -1 per step, 0 on the terminating one.
    fn reward(_: &State, terminated: bool) -> f32 {
        if terminated { 0.0 } else { -1.0 }
    }

    /// `(cos t1, sin t1, cos t2, sin t2, dt1, dt2)` as f32.
    fn observe(s: &State) -> Observation {
        observation_of(&[s[0].cos(), s[0].sin(), s[1].cos(), s[1].sin(), s[2], s[3]])
    }
}

/// The time derivative of `(theta1, theta2, dtheta1, dtheta2)` under torque `a`
/// (Gymnasium's `_dsdt`, book mode).
fn dsdt(s: &State, a: f64) -> State {
    let (m1, m2, l1, lc1, lc2) = (
        LINK_MASS_1,
        LINK_MASS_2,
        LINK_LENGTH_1,
        LINK_COM_POS_1,
        LINK_COM_POS_2,
    );
    let (i1, i2, g) = (LINK_MOI, LINK_MOI, GRAVITY);
    let [theta1, theta2, dtheta1, dtheta2] = *s;
    let d1 =
        m1 * (lc1 * lc1) + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * theta2.cos()) + i1 + i2;
    let d2 = m2 * (lc2 * lc2 + l1 * lc2 * theta2.cos()) + i2;
    let phi2 = m2 * lc2 * g * (theta1 + theta2 - PI / 2.0).cos();
    let phi1 = -m2 * l1 * lc2 * squared(dtheta2) * theta2.sin()
        - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * theta2.sin()
        + (m1 * lc1 + m2 * l1) * g * (theta1 - PI / 2.0).cos()
        + phi2;
    let ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * squared(dtheta1) * theta2.sin() - phi2)
        / (m2 * (lc2 * lc2) + i2 - squared(d2) / d1);
    let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    [dtheta1, dtheta2, ddtheta1, ddtheta2]
}

/// `x**2` as numpy computes it for a float64 scalar: libm's `pow(x, 2.0)`, which rounds
/// differently from `x * x` now and then (15 of the 7532 golden rows). The exponent is
/// hidden from the optimiser, which would otherwise turn the call into `x * x`.
#[inline]
fn squared(x: f64) -> f64 {
    x.powf(std::hint::black_box(2.0))
}

/// One classical Runge-Kutta step over `[0, DT]` (Gymnasium's `rk4` with `t = [0, dt]`;
/// the torque rides along as a fifth component whose derivative is 0).
fn rk4(y0: &State, torque: f64) -> State {
    let dt = DT - 0.0;
    let dt2 = dt / 2.0;
    let along = |k: &State, h: f64| -> State { std::array::from_fn(|i| y0[i] + h * k[i]) };
    let k1 = dsdt(y0, torque);
    let k2 = dsdt(&along(&k1, dt2), torque);
    let k3 = dsdt(&along(&k2, dt2), torque);
    let k4 = dsdt(&along(&k3, dt), torque);
    std::array::from_fn(|i| y0[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// `x` shifted by whole turns into `[m, M]` (Gymnasium's `wrap`).
fn wrap(mut x: f64, m: f64, big_m: f64) -> f64 {
    let diff = big_m - m;
    while x > big_m {
        x -= diff;
    }
    while x < m {
        x += diff;
    }
    x
}

/// `min(max(x, m), M)` with Python's comparison semantics (Gymnasium's `bound`).
fn bound(x: f64, m: f64, big_m: f64) -> f64 {
    let lower = if m > x { m } else { x };
    if big_m < lower { big_m } else { lower }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Acrobot, Env};
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;

    #[test]
    fn reset_is_f32_inside_bounds_and_velocities_stay_bounded() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let mut env = Acrobot::new();
        for _ in 0..20 {
            env.reset(&mut rng);
            assert!(
                env.state()
                    .iter()
                    .all(|&v| v.abs() <= RESET_BOUND && f64::from(v as f32) == v)
            );
            loop {
                let out = env.step(2).expect("running");
                let s = env.state();
                assert!(s[0].abs() <= PI && s[1].abs() <= PI);
                assert!(s[2].abs() <= MAX_VEL_1 && s[3].abs() <= MAX_VEL_2);
                assert_eq!(out.reward, if out.terminated { 0.0 } else { -1.0 });
                if out.terminated || out.truncated {
                    break;
                }
            }
        }
    }

    #[test]
    fn wrap_and_bound_match_gymnasium() {
        assert_eq!(wrap(4.0, -PI, PI), 4.0 - 2.0 * PI);
        assert_eq!(wrap(-7.0, -PI, PI), -7.0 + 2.0 * PI);
        assert_eq!(wrap(1.0, -PI, PI), 1.0);
        assert_eq!(bound(20.0, -MAX_VEL_1, MAX_VEL_1), MAX_VEL_1);
        assert_eq!(bound(-20.0, -MAX_VEL_1, MAX_VEL_1), -MAX_VEL_1);
        assert_eq!(bound(0.5, -MAX_VEL_1, MAX_VEL_1), 0.5);
    }
}
