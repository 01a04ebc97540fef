//! What the actor and learner processes share: CartPole-v1 exactly as Gymnasium runs it,
//! epsilon schedules, the Q-network's parameter layout and forward pass, and seeding.

pub mod cartpole;
pub mod clock;
pub mod linalg;
pub mod messages;
pub mod qnet;
pub mod schedule;
pub mod seed;
pub mod transition;

pub use cartpole::{CartPole, CartPoleError, Observation, State, StepOutcome};
pub use qnet::{Activations, LayerLayout, NetError, NetShape, QNetwork};
pub use schedule::{Decay, Schedule, ScheduleError};
pub use transition::Transition;
