//! What an actor's end of the wire does, whichever transport carries it: iceoryx2 on the
//! learner's host ([`super::ActorLink`]), Zenoh from another host
//! ([`super::RemoteActorLink`]). One actor loop runs over either; the answers both read
//! from the learner's messages (claims, credits, weights) are decided here once.

use super::actor_link::{BatchSource, Claimed, Credit, LinkError, WeightsPoll};
use super::messages::{BatchHeader, Credits, LAYOUT_VERSION, Refusal, WeightsHeader, node_words};
use crate::{EnvId, QNetwork, Transition};

/// An actor's end of the wire.
pub trait ActorTransport {
    /// This actor's identity on the wire (an iceoryx2 node id, or a Zenoh session id).
    fn node_id(&self) -> u128;
    /// Fails once the learner is known to be gone.
    fn check_alive(&self) -> Result<(), LinkError>;
    /// Fails once the learner is gone, or a signal asked this actor to stop.
    fn check_learner(&self) -> Result<(), LinkError> {
        self.check_alive()?;
        if crate::signal::termination_requested() {
            return Err(LinkError::Interrupted);
        }
        Ok(())
    }
    /// Blocks until the learner's first weights arrive and loads them into `net`.
    fn wait_for_weights(&self, net: &mut QNetwork) -> Result<WeightsHeader, LinkError>;
    /// Claims this actor's slot and waits for the learner's answer.
    fn claim(
        &self,
        generation: u32,
        batch_size: usize,
        num_params: usize,
    ) -> Result<Claimed, LinkError>;
    /// Waits until batch `seq` may be produced or the learner says stop.
    fn wait_for_credit(&self, seq: u64) -> Result<Credit, LinkError>;
    /// Loads the newest weights into `net` if they are newer than `current`.
    fn poll_weights(&self, net: &mut QNetwork, current: u64) -> Result<WeightsPoll, LinkError>;
    /// Sends a batch of `count` transitions from `source`; false when nobody received it.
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
    /// Its transitions.
    fn transitions(&self) -> &[Transition];
}

/// The claim message of an actor of `env` for slot `index`.
pub(crate) fn claim_header(
    index: usize,
    generation: u32,
    batch_size: usize,
    num_params: usize,
    env: EnvId,
) -> BatchHeader {
    BatchHeader {
        layout: LAYOUT_VERSION,
        kind: super::Kind::Claim as u32,
        actor: index as u32,
        generation,
        batch_size: batch_size as u32,
        num_params: num_params as u64,
        env: env.code(),
        obs_dim: env.spec().obs_dim as u32,
        num_actions: env.spec().num_actions as u32,
        ..BatchHeader::default()
    }
}

/// What the credits say to the claimant `me` of slot `index`: accepted, refused (with
/// the reason in words), or nothing about it yet.
pub(crate) fn claim_answer(
    c: &Credits,
    index: usize,
    me: u128,
    env: EnvId,
) -> Option<Result<Claimed, LinkError>> {
    let me = node_words(me);
    if c.owner[index] == me {
        return Some(Ok(Claimed {
            generation: c.generation[index],
            steps: c.steps[index],
        }));
    }
    if c.refused[index] != me {
        return None;
    }
    let reason = match Refusal::of(c.refusal[index]) {
        Some(Refusal::Taken) => "another live actor owns it".to_string(),
        Some(Refusal::BatchSize) => {
            "its batch size is not the run's (give the learner's --actor-batch as --batch-size)"
                .into()
        }
        Some(Refusal::Shape) => "its network is not the run's (give the learner's --hidden)".into(),
        Some(Refusal::NoSuchSlot) => "the run has no such slot".into(),
        Some(Refusal::Env) => format!(
            "the run learns another environment than {} (give the learner's --env)",
            env.spec().gym_id
        ),
        Some(Refusal::Transport) => "the slot is for the other transport: local actors take slots 0 to --actors - 1 and the spares after the remote ones, remote actors (--connect) take slots --actors to --actors + --remote-actors - 1".into(),
        None => format!("reason code {}", c.refusal[index]),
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
    /// Takes in the newest credits for slot `index`.
    pub(crate) fn apply(&mut self, c: &Credits, index: usize) {
        self.seen = true;
        self.granted = c.granted[index];
        self.owner = super::node_of(c.owner[index]);
        self.stop = c.stop != 0;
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
pub(crate) fn check_credits_layout(c: &Credits) -> Result<(), LinkError> {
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
    let same = h.env == env.code()
        && h.obs_dim as usize == spec.obs_dim
        && h.num_actions as usize == spec.num_actions;
    if same {
        return Ok(());
    }
    let theirs = EnvId::of_wire(h.env, h.obs_dim, h.num_actions).map_or_else(
        || format!("an unknown environment (code {})", h.env),
        |e| format!("{} (--env {e})", e.spec().gym_id),
    );
    Err(LinkError::Incompatible(format!(
        "run '{run}' learns {theirs} with {} observations and {} actions; this actor steps {} (--env {env}): give the learner's --env",
        h.obs_dim, h.num_actions, spec.gym_id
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
