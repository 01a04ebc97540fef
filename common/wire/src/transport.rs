//! What an actor's end of the wire does, whichever transport carries it: iceoryx2 on the
//! learner's host ([`super::ActorLink`]), Zenoh from another host
//! ([`super::RemoteActorLink`]). One actor loop runs over either; the answers both read
//! from the learner's messages (claims, credits, weights) are decided here once.

use super::error::WireError;
use super::messages::{
    BatchHeader, CreditsHeader, LAYOUT_VERSION, MAX_ACTORS, Refusal, SlotCredits, WeightsHeader,
    node_words,
};
use dqn_env::EnvId;
use dqn_nn::QNetwork;
use std::time::Duration;

/// Why an actor's link to its learner failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The learner's services did not appear in time.
    #[error("no learner for run '{run}' within {secs:.1} s: {detail}")]
    NoLearner {
        /// Run id.
        run: String,
        /// Seconds waited.
        secs: f64,
        /// What was missing.
        detail: String,
    },
    /// The learner process is gone.
    #[error("learner gone: {0}")]
    LearnerGone(String),
    /// The learner refused this actor's claim of its slot.
    #[error("slot {index} refused: {reason}")]
    Refused {
        /// The slot.
        index: u32,
        /// Why, in words.
        reason: String,
    },
    /// The learner gave the slot to another actor (this one was declared stalled or lost).
    #[error("slot {0} was taken from this actor (the learner declared it stalled or lost)")]
    SlotLost(u32),
    /// A termination signal (SIGTERM, SIGINT) asked this actor to stop.
    #[error("stopped by a signal")]
    Interrupted,
    /// Every actor slot of the run is in use.
    #[error("run '{run}' has {slots} actor slots and all are in use")]
    Full {
        /// Run id.
        run: String,
        /// The run's actor slots.
        slots: usize,
    },
    /// The learner speaks another message layout or has another network shape.
    #[error("incompatible learner: {0}")]
    Incompatible(String),
    /// The actor slot cannot exist in any run.
    #[error("actor index {0} is not below {MAX_ACTORS}")]
    BadIndex(u32),
    /// The run has fewer slots than the actor's index.
    #[error(
        "slot {index} refused: the run has {slots} actor slots, 0 to {} (the learner's --join-slots adds slots for actors joined by hand)",
        slots.saturating_sub(1)
    )]
    NoSuchSlot {
        /// The slot asked for.
        index: u32,
        /// The run's slots.
        slots: u32,
    },
    /// A transport operation failed.
    #[error(transparent)]
    Wire(#[from] WireError),
}

/// What waiting for credit ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Credit {
    /// The next batch may be produced.
    Granted,
    /// The learner asked the actor to finish.
    Stop,
}

/// What a weights poll found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightsPoll {
    /// Nothing newer.
    Unchanged,
    /// Newer weights, now loaded.
    Applied(WeightsHeader),
    /// The learner asked the actor to finish.
    Stop,
}

/// Where an actor connects and how patient it is.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// Run id of the learner.
    pub run: String,
    /// This actor's slot.
    pub index: u32,
    /// Transitions per batch.
    pub batch_size: usize,
    /// The environment this actor steps; the run's must be the same.
    pub env: dqn_env::EnvId,
    /// How long to wait for the learner's services and first weights.
    pub connect_timeout: Duration,
    /// How long a send may wait on a full queue before the actor checks that the learner
    /// still runs (it waits on while it does). Over iceoryx2; over Zenoh a send waits on
    /// the link, and the lease says when the learner is gone.
    pub send_timeout: Duration,
}

/// What the learner gave a claimant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Claimed {
    /// The incarnation number (for the actor's random streams and the learner's books).
    pub generation: u32,
    /// Env steps the slot had taken: the actor's schedule continues from here.
    pub steps: u64,
}

/// Produces the transitions of one batch, then completes its header once they are written.
pub trait BatchSource {
    /// Writes the next transition of the batch into `out`: one record's words at the
    /// run's stride ([`crate::record::write_transition`], [`crate::record::write_fields`]).
    fn next(&mut self, out: &mut [f32]);
    /// Fills the header fields known only after the batch (env steps, epsilon, send time).
    fn finish(&mut self, header: &mut BatchHeader);
}

/// The empty source of a claim and the final message.
pub(crate) struct Farewell;

impl BatchSource for Farewell {
    fn next(&mut self, out: &mut [f32]) {
        out.fill(0.0);
    }

    fn finish(&mut self, header: &mut BatchHeader) {
        header.send_time_ns = dqn_os::clock::monotonic_ns();
    }
}

/// An actor's end of the wire.
pub trait ActorTransport {
    /// This actor's identity on the wire (an iceoryx2 node id, or a Zenoh session id).
    fn node_id(&self) -> u128;
    /// Fails once the learner is known to be gone, as of now.
    fn check_alive(&self) -> Result<(), LinkError>;
    /// Fails once the learner is gone, or a signal asked this actor to stop. It runs
    /// before every batch: a transport may answer from a look a few milliseconds old.
    fn check_learner(&self) -> Result<(), LinkError> {
        self.check_alive()?;
        if dqn_os::signal::termination_requested() {
            return Err(LinkError::Interrupted);
        }
        Ok(())
    }
    /// Blocks until the learner's first weights arrive and loads them into `net`.
    fn wait_for_weights(&self, net: &mut QNetwork) -> Result<WeightsHeader, LinkError>;
    /// Claims this actor's slot, for batches of `batch_size` and a network of shape
    /// `net`, and waits for the learner's answer.
    fn claim(
        &self,
        generation: u32,
        batch_size: usize,
        net: &dqn_nn::NetShape,
    ) -> Result<Claimed, LinkError>;
    /// Waits until batch `seq` may be produced or the learner says stop.
    fn wait_for_credit(&self, seq: u64) -> Result<Credit, LinkError>;
    /// Loads the newest weights into `net` if they are newer than `current`.
    fn poll_weights(&self, net: &mut QNetwork, current: u64) -> Result<WeightsPoll, LinkError>;
    /// Sends a batch of `count` transitions from `source`, records of the actor's env's
    /// width; false when nobody received it.
    fn send_batch(
        &self,
        count: usize,
        header: &mut BatchHeader,
        source: &mut dyn BatchSource,
    ) -> Result<bool, LinkError>;
    /// Sends the final message, which frees the slot.
    fn send_last(&self, header: &BatchHeader) -> Result<(), LinkError>;
}

/// A received batch on the learner's side, whichever transport brought it.
pub trait Incoming {
    /// Its header (checked by the learner before use).
    fn header(&self) -> &BatchHeader;
    /// Its payload's words: records of the run's width, once the learner has checked
    /// that they are a whole number of them ([`crate::RecordSlice::new`]).
    fn words(&self) -> &[f32];
}

/// The claim message of `who`.
fn claim_header(who: &Claimant<'_>) -> BatchHeader {
    let env = who.env.spec();
    BatchHeader {
        layout: LAYOUT_VERSION,
        kind: super::Kind::Claim as u32,
        actor: who.index as u32,
        generation: who.generation,
        batch_size: who.batch_size as u32,
        num_params: who.net.num_params() as u64,
        env: who.env.code(),
        obs_dim: env.obs_dim as u32,
        num_actions: env.num_actions as u32,
        head: super::head_code(who.net.head()),
        ..BatchHeader::default()
    }
}

/// Who claims, and how long it waits for the answer.
pub(crate) struct Claimant<'a> {
    /// The run's id.
    pub run: &'a str,
    /// The slot claimed.
    pub index: usize,
    /// The env the claimant steps.
    pub env: EnvId,
    /// How long the answer may take.
    pub timeout: Duration,
    /// The generation asked for (or [`super::ASSIGN_GENERATION`]).
    pub generation: u32,
    /// Transitions per batch it will send.
    pub batch_size: usize,
    /// Its network's shape.
    pub net: &'a dqn_nn::NetShape,
}

/// Sends `link`'s claim of its slot and waits for the learner's answer, reading the
/// newest credits with `newest` and sleeping with `sleep` between looks: one procedure
/// for both transports, which differ only in how they read and wait.
pub(crate) fn claim_slot(
    link: &impl ActorTransport,
    who: &Claimant<'_>,
    mut newest: impl FnMut() -> Result<Option<SlotCredits>, LinkError>,
    mut sleep: impl FnMut() -> Result<(), LinkError>,
) -> Result<Claimed, LinkError> {
    let mut claim = claim_header(who);
    link.send_batch(0, &mut claim, &mut Farewell)?;
    let start = std::time::Instant::now();
    loop {
        if let Some(c) = newest()?
            && let Some(answer) = claim_answer(&c, who.index, link.node_id(), who.env)
        {
            return answer;
        }
        link.check_learner()?;
        if start.elapsed() >= who.timeout {
            return Err(LinkError::NoLearner {
                run: who.run.to_string(),
                secs: start.elapsed().as_secs_f64(),
                detail: "the learner did not answer the slot claim".into(),
            });
        }
        sleep()?;
    }
}

/// What the credits say to the claimant `me` of slot `index`: accepted, refused (with
/// the reason in words), or nothing about it yet.
pub(crate) fn claim_answer(
    c: &SlotCredits,
    index: usize,
    me: u128,
    env: EnvId,
) -> Option<Result<Claimed, LinkError>> {
    let Some(slot) = c.slot else {
        return Some(Err(LinkError::NoSuchSlot {
            index: index as u32,
            slots: c.header.slots,
        }));
    };
    let me = node_words(me);
    if slot.owner == me {
        return Some(Ok(Claimed {
            generation: slot.generation,
            steps: slot.steps,
        }));
    }
    if slot.refused != me {
        return None;
    }
    let reason = match Refusal::of(slot.refusal) {
        Some(Refusal::Taken) => "another live actor owns it".to_string(),
        Some(Refusal::BatchSize) => {
            "its batch size is not the run's (give the learner's --actor-batch as --batch-size)"
                .into()
        }
        Some(Refusal::Shape) => "its network is not the run's (give the learner's --hidden, and --dueling if it has it)".into(),
        Some(Refusal::NoSuchSlot) => "the run has no such slot".into(),
        Some(Refusal::Env) => format!(
            "the run learns another environment than {} with its sizes (an actor joins a run of its own env, or an external run of its env's sizes)",
            env.spec().gym_id
        ),
        Some(Refusal::Transport) => "the slot is for the other transport: local actors take slots 0 to --actors - 1 and the spares after the remote ones, remote actors (--connect) take slots --actors to --actors + --remote-actors - 1".into(),
        Some(Refusal::Secret) => "its messages do not carry the run secret's tag: give the learner's run-secret file (in its run directory) as --run-secret-file".into(),
        None => format!("reason code {}", slot.refusal),
    };
    Some(Err(LinkError::Refused {
        index: index as u32,
        reason,
    }))
}

/// What an actor knows of its slot from the newest credits.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct SlotView {
    granted: u64,
    owner: u128,
    stop: bool,
    seen: bool,
}

impl SlotView {
    /// Takes in the newest credits of the slot (a slot the run does not have is owned
    /// by nobody).
    pub(crate) fn apply(&mut self, c: &SlotCredits) {
        let slot = c.slot.unwrap_or_default();
        self.seen = true;
        self.granted = slot.granted;
        self.owner = super::node_of(slot.owner);
        self.stop = c.header.stop != 0;
    }

    /// Whether the newest credits name `me` as the slot's owner.
    #[cfg(feature = "remote")]
    pub(crate) fn held_by(&self, me: u128) -> bool {
        self.owner == me
    }

    /// Whether batch `seq` of the owner `me` of slot `index` may be produced: `None`
    /// while it must wait.
    pub(crate) fn credit(
        &self,
        seq: u64,
        me: u128,
        index: usize,
    ) -> Option<Result<Credit, LinkError>> {
        if self.stop {
            return Some(Ok(Credit::Stop));
        }
        if self.seen && self.owner != me {
            return Some(Err(LinkError::SlotLost(index as u32)));
        }
        (seq < self.granted).then_some(Ok(Credit::Granted))
    }
}

/// Refuses credits of another layout.
pub(crate) fn check_credits_layout(c: &CreditsHeader) -> Result<(), LinkError> {
    if c.layout == LAYOUT_VERSION {
        return Ok(());
    }
    Err(LinkError::Incompatible(format!(
        "learner sends credit layout {}, this actor speaks {LAYOUT_VERSION}",
        c.layout
    )))
}

/// Refuses weights of another layout, or of a run on another environment (naming both).
pub(crate) fn check_weights(h: &WeightsHeader, run: &str, env: EnvId) -> Result<(), LinkError> {
    if h.layout != LAYOUT_VERSION {
        return Err(LinkError::Incompatible(format!(
            "learner sends message layout {}, this actor speaks {LAYOUT_VERSION}",
            h.layout
        )));
    }
    let spec = env.spec();
    let run_env = EnvId::of_wire(h.env, h.obs_dim, h.num_actions);
    if run_env.is_some_and(|r| r.admits(env)) {
        return Ok(());
    }
    let theirs = run_env.map_or_else(
        || format!("an unknown environment (code {})", h.env),
        |e| format!("{} (--env {e})", e.spec().gym_id),
    );
    Err(LinkError::Incompatible(format!(
        "run '{run}' learns {theirs} with {} observations and {} actions; this actor steps {} (--env {env}) with {} and {}: an actor joins a run of its own env, or an external run of its env's sizes",
        h.obs_dim, h.num_actions, spec.gym_id, spec.obs_dim, spec.num_actions
    )))
}

/// What weights `h` with `params` mean to an actor holding version `current`: stop,
/// nothing newer, or newer weights loaded into `net` (refused when the shape differs).
pub(crate) fn apply_weights(
    h: &WeightsHeader,
    params: &[f32],
    net: &mut QNetwork,
    current: u64,
) -> Result<WeightsPoll, LinkError> {
    if h.stop != 0 {
        return Ok(WeightsPoll::Stop);
    }
    if h.version <= current {
        return Ok(WeightsPoll::Unchanged);
    }
    net.load_params(params).map_err(|e| {
        LinkError::Incompatible(format!(
            "{e}: its network is not the run's (give the learner's --hidden)"
        ))
    })?;
    Ok(WeightsPoll::Applied(*h))
}
