//! What the actor and learner processes share: the environments exactly as Gymnasium runs
//! them,
//! epsilon schedules, the Q-network's parameter layout and forward pass, seeding, the
//! stepping of an environment into transitions, and the wire protocol between them.

pub mod clock;
pub mod console;
pub mod env;
pub mod kernels;
pub mod launch;
pub mod linalg;
pub mod memory;
pub mod qnet;
pub mod schedule;
pub mod seed;
pub mod signal;
pub mod simd;
pub mod stepper;
pub mod transition;
pub mod vec_stepper;
pub mod wire;

pub use env::{
    AnyEnv, CartPole, Env, EnvError, EnvId, EnvSpec, ExternalSizeError, MAX_EXTERNAL_ACTIONS,
    MAX_OBS_DIM, Observation, StepOutcome,
};
pub use qnet::{Activations, LayerLayout, NetError, NetShape, QNetwork};
pub use schedule::{Decay, Schedule, ScheduleError};
pub use stepper::{Episode, Step, Stepper, StepperState};
pub use transition::Transition;
pub use vec_stepper::{MAX_ENVS_PER_ACTOR, VecStepper};
