//! The synchronous engine: one thread steps the environment and the session in turn, in
//! CleanRL's order. Bit-for-bit deterministic for a seed (with no `max_seconds` budget),
//! and a run resumed from a checkpoint continues exactly as the uninterrupted run would.

use super::error::RunError;
use super::nstep::NStep;
use super::outcome::RunMetrics;
use super::session::Session;
use super::state::{EngineState, SyncState};
use dqn_nn::Activations;
use dqn_rollout::Stepper;
use dqn_wire::Records;

/// Runs `session` to its end; `resumed` is the engine state of the checkpoint it
/// continues, if any.
pub fn run(mut session: Session<'_>, resumed: Option<EngineState>) -> Result<RunMetrics, RunError> {
    let h = &session.config().hyper;
    let layout = session.agent().layout();
    let window = NStep::new(h.n_step, h.gamma, layout);
    let scorer = h.scorer();
    let (stepper, mut window) = match resumed {
        Some(EngineState::Sync(s)) => (
            Stepper::restore(h.env, h.schedule, &s.stepper)?,
            s.pending
                .iter()
                .all(|t| t.is_valid(&h.env.spec()))
                .then(|| window.restored(&s.pending))
                .flatten()
                .ok_or(RunError::PendingSteps {
                    pending: s.pending.len(),
                    n_step: h.n_step,
                })?,
        ),
        Some(other) => return Err(RunError::wrong_engine(other.engine(), h.engine)),
        None => (Stepper::new(h.env, h.schedule, h.seed, 0)?, window),
    };
    let mut stepper = stepper.scored(scorer);
    let state = |stepper: &Stepper, window: &NStep| {
        EngineState::Sync(SyncState {
            stepper: stepper.state(),
            pending: window.pending(),
        })
    };
    let mut acts = Activations::new(session.agent().online().shape(), 1);
    let mut step_record = Records::with_capacity(layout, 1);
    let reason = loop {
        if let Some(reason) = session.exhausted() {
            break reason;
        }
        let step = stepper.step(session.agent().online(), &mut acts)?;
        step_record.clear_as(layout);
        step_record.push_transition(&step.transition);
        window.push(step_record.get(0), |r| session.insert(r, scorer.is_some()));
        if let Some(episode) = step.episode {
            session.episode(episode, step.epsilon)?;
        }
        session.train(session.owed())?;
        if let Some(reason) = session.due(&|| state(&stepper, &window))? {
            break reason;
        }
    };
    session.finish(reason, state(&stepper, &window))
}
