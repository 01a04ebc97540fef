//! Stepping environments into transitions: one env or several per actor, each action
//! chosen epsilon-greedily under a decay schedule, every random stream seeded from the
//! run's one seed, and the actor command line a learner spawns.

pub mod launch;
pub mod schedule;
pub mod score;
pub mod seed;
pub mod stepper;
pub mod synthetic;
pub mod vec_stepper;

pub use schedule::{Decay, Schedule, ScheduleError};
pub use score::Scorer;
pub use stepper::{Episode, Step, Stepper, StepperState};
pub use synthetic::SyntheticStepper;
pub use vec_stepper::{MAX_ENVS_PER_ACTOR, VecStepper};
