//! The synchronous engine: one thread steps the environment and the session in turn, in
//! CleanRL's order. Bit-for-bit deterministic for a seed (with no `max_seconds` budget),
//! and a run resumed from a checkpoint continues exactly as the uninterrupted run would.

use super::error::RunError;
use super::outcome::RunMetrics;
use super::session::Session;
use super::state::EngineState;
use dqn_nn::Activations;
use dqn_rollout::Stepper;

/// Runs `session` to its end; `resumed` is the engine state of the checkpoint it
/// continues, if any.
pub fn run(mut session: Session<'_>, resumed: Option<EngineState>) -> Result<RunMetrics, RunError> {
    let h = &session.config().hyper;
    let mut stepper = match resumed {
        Some(EngineState::Sync(s)) => Stepper::restore(h.env, h.schedule, &s)?,
        Some(other) => return Err(RunError::wrong_engine(other.engine(), h.engine)),
        None => Stepper::new(h.env, h.schedule, h.seed, 0)?,
    };
    let mut acts = Activations::new(session.agent().online().shape(), 1);
    let reason = loop {
        if let Some(reason) = session.exhausted() {
            break reason;
        }
        let step = stepper.step(session.agent().online(), &mut acts)?;
        session.insert(&step.transition);
        if let Some(episode) = step.episode {
            session.episode(episode, step.epsilon)?;
        }
        session.train(session.owed())?;
        if let Some(reason) = session.due(&|| EngineState::Sync(stepper.state()))? {
            break reason;
        }
    };
    session.finish(reason, EngineState::Sync(stepper.state()))
}
