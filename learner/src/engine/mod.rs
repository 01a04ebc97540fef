//! Engines: the loops that connect environment stepping to the learner. They share the
//! learner core, the evaluator and the recorder.

pub mod core;
pub mod eval;
pub mod ipc;
pub mod record;
pub mod sync;
