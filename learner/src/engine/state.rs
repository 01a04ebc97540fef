//! Each engine's own resumable state, beside the agent's and the recorder's in a
//! checkpoint.

use super::ipc::ledger::LedgerState;
use dqn_rollout::StepperState;
use dqn_wire::Transition;

/// The multi-process engine's own state. Actors start afresh on resume, as new
/// incarnations that continue their slots' schedules.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IpcState {
    /// The next unused actor incarnation number, so that resumed actors explore anew.
    pub next_generation: u32,
    /// Env steps each actor slot has taken (its schedule continues from there).
    #[serde(default)]
    pub slot_steps: Vec<u64>,
    /// The transport's counts so far.
    #[serde(default)]
    pub ledger: LedgerState,
}

/// The sync engine's own state: its stepper, and the steps its n-step window holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SyncState {
    /// The environment and random streams.
    #[serde(flatten)]
    pub stepper: StepperState,
    /// Single steps waiting for their n-step sums, oldest first (none with one-step
    /// returns, and in checkpoints written before them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pending: Vec<Transition>,
}

/// Which engine wrote a checkpoint, with its state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EngineState {
    /// The sync engine.
    Sync(SyncState),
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
