//! Each engine's own resumable state, beside the agent's and the recorder's in a
//! checkpoint.

use dqn_common::StepperState;

/// The multi-process engine's own state (actors start afresh on resume).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IpcState {
    /// The next unused actor incarnation number, so that resumed actors explore anew.
    pub next_generation: u32,
}

/// Which engine wrote a checkpoint, with its state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EngineState {
    /// The sync engine: its one stepper (environment and random streams).
    Sync(StepperState),
    /// The ipc engine.
    Ipc(IpcState),
}

impl EngineState {
    /// The engine that wrote this state.
    pub fn engine(&self) -> crate::config::Engine {
        match self {
            Self::Sync(_) => crate::config::Engine::Sync,
            Self::Ipc(_) => crate::config::Engine::Ipc,
        }
    }
}
