//! The zero-copy messages between actor and learner processes, and their service names.
//!
//! Transitions travel as a slice `[Transition]` with a [`BatchHeader`]; weights as a slice
//! `[f32]` (the flat layout of [`crate::qnet`]) with a [`WeightsHeader`]. Every service name
//! carries the run id, so two runs on one machine never see each other's data. Both
//! headers carry [`LAYOUT_VERSION`] so that a peer built with another layout is refused.

use iceoryx2::prelude::ZeroCopySend;

/// Changes whenever a message layout changes.
pub const LAYOUT_VERSION: u32 = 3;

/// Header of one batch of transitions from one actor.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct BatchHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// Index of the sending actor.
    pub actor: u32,
    /// Incarnation of the actor: 0 for the first process in its slot, a new number for
    /// every respawn (its sequence numbers start again at 0).
    pub generation: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// 0, 1, 2, ... per actor incarnation: a gap means lost batches.
    pub seq: u64,
    /// Transitions the actor refused to send so far (non-finite values).
    pub rejected: u64,
    /// Version of the weights the actor acted with (0: its initial weights).
    pub policy_version: u64,
    /// [`crate::clock::monotonic_ns`] when the batch was sent.
    pub send_time_ns: u64,
    /// Publish -> applied time of the weights the actor applied since its last batch, in
    /// ns (0: none applied).
    pub weight_staleness_ns: u64,
    /// The actor's env steps so far, this batch included.
    pub env_steps: u64,
    /// Epsilon at the batch's last step.
    pub epsilon: f64,
    /// 1 on the actor's last message: no transitions, `seq` is the number of batches sent.
    pub last: u32,
    /// Transitions in the payload.
    pub count: u32,
}

/// Header of one weights broadcast from the learner.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct WeightsHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// 1 tells every actor to finish: send its last message and exit.
    pub stop: u32,
    /// Process id of the learner, so that actors notice at once when it dies.
    pub learner_pid: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Increases with every broadcast, starting at 1.
    pub version: u64,
    /// Gradient steps behind these weights.
    pub updates: u64,
    /// [`crate::clock::monotonic_ns`] when published.
    pub publish_time_ns: u64,
}

/// Most actors one run can have (the size of [`Credits::granted`]).
pub const MAX_ACTORS: usize = 64;

/// Flow control, learner -> actors: actor `i` may have sent `granted[i]` batches in all.
/// An actor steps its env only while it holds a credit, so a batch is fresh when sent
/// and no actor can crowd the others out of the learner's queue.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Credits {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Batches each actor may have sent in total.
    pub granted: [u64; MAX_ACTORS],
}

/// Service carrying [`Credits`], learner -> actors (latest value wins).
pub fn credits_service(run: &str) -> String {
    format!("dqn/{run}/credits")
}

/// Event service the learner notifies after granting credits.
pub fn credits_event_service(run: &str) -> String {
    format!("dqn/{run}/credits-ready")
}

/// Service carrying transition batches, actors -> learner.
pub fn transitions_service(run: &str) -> String {
    format!("dqn/{run}/transitions")
}

/// Service carrying weights, learner -> actors.
pub fn weights_service(run: &str) -> String {
    format!("dqn/{run}/weights")
}

/// Event service actors notify after each send, so the learner sleeps until data comes.
pub fn data_event_service(run: &str) -> String {
    format!("dqn/{run}/data-ready")
}

/// Checks that a run id is usable in service names: 1-64 of `[A-Za-z0-9_-]`.
pub fn validate_run_id(run: &str) -> Result<(), String> {
    let ok = !run.is_empty()
        && run.len() <= 64
        && run
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "run id '{run}' must be 1-64 characters of A-Z, a-z, 0-9, '_' or '-'"
        ))
    }
}

/// True while process `pid` is running. A zombie (dead but not yet reaped by its parent)
/// counts as dead: a crashed learner can stay a zombie for a long time.
pub fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the parenthesised command name, which may itself contain ')'.
        Ok(stat) => match stat
            .rfind(')')
            .and_then(|i| stat[i + 1..].split_whitespace().next())
        {
            Some("Z" | "X" | "x") => false,
            Some(_) => true,
            None => false,
        },
        Err(_) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_alive_and_a_reaped_child_is_not() {
        assert!(process_alive(std::process::id()));
        let mut child = std::process::Command::new("true")
            .spawn()
            .expect("spawn true");
        let pid = child.id();
        child.wait().expect("reap");
        assert!(!process_alive(pid));
    }

    #[test]
    fn an_unreaped_child_counts_as_dead() {
        let mut child = std::process::Command::new("true")
            .spawn()
            .expect("spawn true");
        let pid = child.id();
        let start = std::time::Instant::now();
        // `true` exits at once; until reaped it is a zombie, which is not alive.
        while process_alive(pid) {
            assert!(
                start.elapsed() < std::time::Duration::from_secs(10),
                "zombie seen as alive"
            );
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        child.wait().expect("reap");
    }

    #[test]
    fn run_ids_are_checked() {
        assert!(validate_run_id("r123-abc_D").is_ok());
        for bad in ["", "a b", "x/y", &"z".repeat(65)] {
            assert!(validate_run_id(bad).is_err(), "{bad:?}");
        }
    }
}
