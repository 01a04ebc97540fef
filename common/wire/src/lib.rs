//! The actor/learner protocol, both halves in one place: the message types, the run's
//! services with their settings and role constructors, the learner's end
//! ([`LearnerLink`]) and an actor's end ([`ActorLink`]) on this host (iceoryx2), and
//! both ends across hosts ([`remote`], Zenoh). An actor runs over either through
//! [`ActorTransport`]; the learner serves both at once.
//!
//! Every service name carries the run id, so two runs on one machine never see each
//! other's data. Both sides create their iceoryx2 node with iceoryx2's signal handling
//! disabled: a process's signals belong to the process (the learner's own handler), not
//! to the transport.

mod actor_link;
mod error;
mod learner_link;
pub mod liveness;
pub mod messages;
pub mod record;
pub mod remote;
pub mod services;
mod transition;
mod transport;

pub use actor_link::ActorLink;
pub use error::{RunIdError, WireError};
pub use learner_link::{BatchSample, Doorbell, LearnerLink, StaleCleanup};
pub use messages::{
    ASSIGN_GENERATION, BatchHeader, Credits, CreditsHeader, Kind, LAYOUT_VERSION, MAX_ACTORS,
    MAX_LANES, Refusal, SlotCredit, SlotCredits, WeightsHeader, head_code, node_of, node_words,
};
pub use record::{MAX_OBS_WIDTH, Record, RecordLayout, RecordSlice, Records, WidthError};
#[cfg(feature = "remote")]
pub use remote::RemoteActorLink;
pub use remote::{RemoteBatch, RemoteConfig, RemoteLearnerLink, RemoteMessage};
pub use services::{Settings, SharedMemory, shared_memory_free};
pub use transition::{MAX_N_STEP, Transition};
pub use transport::{
    ActorTransport, BatchSource, Claimed, Credit, Incoming, LinkConfig, LinkError, WeightsPoll,
};

/// Checks that a run id is usable in service names: 1-64 of `[A-Za-z0-9_-]`.
pub fn validate_run_id(run: &str) -> Result<(), RunIdError> {
    let ok = !run.is_empty()
        && run.len() <= 64
        && run
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(RunIdError(run.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_checked() {
        assert!(validate_run_id("r123-abc_D").is_ok());
        for bad in ["", "a b", "x/y", &"z".repeat(65)] {
            assert!(validate_run_id(bad).is_err(), "{bad:?}");
        }
    }
}
