//! The actor process: one environment (or several stepped together), its own epsilon
//! schedule and seed, and a copy of the Q-network. On the learner's host it writes
//! transitions straight into loaned shared-memory batches (iceoryx2); from another host it
//! sends them over Zenoh (`--connect`). Either way it applies newer weights as soon as
//! they are published.

use dqn_env::EnvError;
use dqn_nn::{Activations, Head, NetError, NetShape, QNetwork};
use dqn_os::clock::monotonic_ns;
use dqn_rollout::launch::ActorArgs;
use dqn_rollout::seed::{self, Stream};
use dqn_rollout::stepper::actor_stream;
use dqn_rollout::{MAX_ENVS_PER_ACTOR, SyntheticStepper, VecStepper};
use dqn_wire::record::{self, RecordLayout, WidthError};
#[cfg(feature = "remote")]
use dqn_wire::remote::{RemoteActorConfig, check_endpoint, check_lease, check_security};
use dqn_wire::{
    ActorLink, ActorTransport, BatchHeader, BatchSource, Claimed, Credit, Kind, LAYOUT_VERSION,
    LinkConfig, LinkError, MAX_ACTORS, RunIdError, WeightsPoll,
};
#[cfg(feature = "remote")]
use dqn_wire::{RemoteActorLink, RemoteConfig};
use std::time::Duration;

/// Most transitions in one batch (the learner's cap too).
pub const MAX_BATCH: usize = 4096;

/// Longest wait that can be asked for, in seconds (a day).
pub const MAX_WAIT_SECS: f64 = 86_400.0;

/// Everything one actor needs.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorConfig {
    /// Who it is and how it acts: run, slot, schedule, seed, batch, network; its
    /// `generation` is the one the learner reserved for it, or [`dqn_wire::ASSIGN_GENERATION`] for
    /// an actor joined by hand.
    pub args: ActorArgs,
    /// How long to wait for the learner's services and first weights.
    pub connect_timeout: Duration,
    /// How long a full learner queue may block a send before the actor checks that the
    /// learner still runs (it waits on while it does).
    pub send_timeout: Duration,
    /// The learner's Zenoh endpoint and lease, for an actor on another host (None: the
    /// learner is on this host, reached over iceoryx2).
    #[cfg(feature = "remote")]
    pub remote: Option<RemoteConfig>,
}

/// A configuration value the actor cannot work with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The run id cannot be used in service names.
    #[error(transparent)]
    RunId(#[from] RunIdError),
    /// The slot does not exist.
    #[error("index {0} must be below {MAX_ACTORS}")]
    Index(u32),
    /// Batches of zero or too many transitions.
    #[error("batch size {0} must be in 1..={MAX_BATCH}")]
    BatchSize(usize),
    /// No envs, or more than one actor may step.
    #[error("{0} envs per actor: must be in 1..={MAX_ENVS_PER_ACTOR}")]
    Envs(usize),
    /// A batch that does not hold whole rounds of the envs (transition `i` of a batch is
    /// env lane `i % envs`).
    #[error("batch size {batch} must be a multiple of the {envs} envs per actor")]
    BatchOfRounds {
        /// Transitions per batch.
        batch: usize,
        /// Envs stepped together.
        envs: usize,
    },
    /// The network shape is unusable.
    #[error(transparent)]
    Shape(#[from] NetError),
    /// A scoring discount outside [0, 1].
    #[error("discount {0} must be a number in [0, 1]")]
    Gamma(f32),
    /// An external env is stepped by the actor that brings it (e.g. a Python actor).
    #[error(
        "this actor steps cartpole, acrobot or mountaincar; an external env's actors bring their own env (see python/)"
    )]
    External,
    /// The env's observations do not fit a record.
    #[error(transparent)]
    Width(#[from] WidthError),
    /// The learner's endpoint is not `tcp/HOST:PORT` or `quic/HOST:PORT`.
    #[error("{0}")]
    Endpoint(String),
    /// The lease is out of bounds.
    #[error("{0}")]
    Lease(String),
    /// TLS files given without a `quic/` endpoint, missing for one, or unreadable.
    #[error("{0}")]
    Tls(String),
}

/// Why an actor stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// Bad configuration.
    #[error("invalid configuration: {0}")]
    Config(#[from] ConfigError),
    /// The link to the learner failed (no learner, learner gone, incompatible, transport).
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The environment was misused (a bug, reported instead of hidden).
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// What an actor did, reported when it exits.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ActorReport {
    /// Batches sent.
    pub batches_sent: u64,
    /// Batches no subscriber received (send reported 0 receivers).
    pub batches_undelivered: u64,
    /// Env steps taken.
    pub env_steps: u64,
    /// Weight versions applied.
    pub weight_updates: u64,
    /// Transitions refused for non-finite values (never sent).
    pub rejected: u64,
    /// Version of the last weights applied.
    pub policy_version: u64,
    /// The incarnation the learner gave this actor.
    pub generation: u32,
    /// A signal stopped the actor (it still sent its last message).
    pub interrupted: bool,
}

impl ActorConfig {
    /// Checks every value before anything connects.
    pub fn validate(&self) -> Result<NetShape, ConfigError> {
        let a = &self.args;
        dqn_wire::validate_run_id(&a.run)?;
        if a.index as usize >= MAX_ACTORS {
            return Err(ConfigError::Index(a.index));
        }
        if !(1..=MAX_BATCH).contains(&a.batch_size) {
            return Err(ConfigError::BatchSize(a.batch_size));
        }
        if !(1..=MAX_ENVS_PER_ACTOR).contains(&a.envs) {
            return Err(ConfigError::Envs(a.envs));
        }
        if !a.batch_size.is_multiple_of(a.envs) {
            return Err(ConfigError::BatchOfRounds {
                batch: a.batch_size,
                envs: a.envs,
            });
        }
        if a.env.is_external() {
            return Err(ConfigError::External);
        }
        RecordLayout::of_env(a.env)?;
        #[cfg(feature = "remote")]
        if let Some(r) = &self.remote {
            check_endpoint(&r.endpoint, false).map_err(ConfigError::Endpoint)?;
            check_lease(r.lease).map_err(ConfigError::Lease)?;
            check_security(&r.endpoint, r.tls.as_ref()).map_err(ConfigError::Tls)?;
        }
        if let Some(s) = a.scorer
            && !(0.0..=1.0).contains(&s.gamma)
        {
            return Err(ConfigError::Gamma(s.gamma));
        }
        let shape = NetShape::for_env_with(a.env.spec(), &a.hidden, Head::of(a.dueling))?;
        shape.check_fits()?;
        Ok(shape)
    }
}

/// The envs an actor steps: Gymnasium's built-in ones (their steps made into records of
/// their width), or synthetic ones (which write their records themselves).
enum Rollout {
    Gym(VecStepper, RecordLayout),
    Synthetic(SyntheticStepper),
}

impl Rollout {
    fn steps(&self) -> u64 {
        match self {
            Self::Gym(s, _) => s.steps(),
            Self::Synthetic(s) => s.steps(),
        }
    }

    /// Transitions refused for non-finite values (a synthetic env makes none).
    fn rejected(&self) -> u64 {
        match self {
            Self::Gym(s, _) => s.rejected(),
            Self::Synthetic(_) => 0,
        }
    }

    fn lanes(&self) -> usize {
        match self {
            Self::Gym(s, _) => s.len(),
            Self::Synthetic(s) => s.len(),
        }
    }

    fn scores(&self) -> bool {
        match self {
            Self::Gym(s, _) => s.scores(),
            Self::Synthetic(s) => s.scores(),
        }
    }

    fn epsilon(&self) -> f64 {
        match self {
            Self::Gym(s, _) => s.epsilon(),
            Self::Synthetic(s) => s.epsilon(),
        }
    }

    /// Takes the next step and writes its record into `out`.
    fn step_into(
        &mut self,
        out: &mut [f32],
        net: &QNetwork,
        acts: &mut Activations,
    ) -> Result<(), EnvError> {
        match self {
            Self::Gym(s, layout) => {
                let step = s.step(net, acts)?;
                record::write_transition(out, *layout, &step.transition);
                Ok(())
            }
            Self::Synthetic(s) => s.step_into(out, net, acts),
        }
    }
}

/// Acting in the env as the source of a batch.
struct Acting<'a> {
    rollout: &'a mut Rollout,
    net: &'a QNetwork,
    acts: &'a mut Activations,
    failure: Option<EnvError>,
}

impl BatchSource for Acting<'_> {
    fn next(&mut self, out: &mut [f32]) {
        if self.failure.is_some() {
            return out.fill(0.0);
        }
        if let Err(e) = self.rollout.step_into(out, self.net, self.acts) {
            self.failure = Some(e);
            out.fill(0.0);
        }
    }

    fn finish(&mut self, header: &mut BatchHeader) {
        header.env_steps = self.rollout.steps();
        header.lanes = self.rollout.lanes() as u32;
        header.scored = u32::from(self.rollout.scores());
        header.rejected = self.rollout.rejected();
        header.epsilon = self.rollout.epsilon();
        header.send_time_ns = monotonic_ns();
    }
}

/// Runs one actor until the learner says stop, or a signal does (then it sends its last
/// message first, so the learner frees its slot). `on_claimed` hears what the learner
/// gave it once its claim of the slot is accepted.
pub fn run(
    cfg: &ActorConfig,
    on_claimed: impl FnOnce(&Claimed),
) -> Result<ActorReport, ActorError> {
    let shape = cfg.validate()?;
    let a = &cfg.args;
    let link = LinkConfig {
        run: a.run.clone(),
        index: a.index,
        batch_size: a.batch_size,
        env: a.env,
        connect_timeout: cfg.connect_timeout,
        send_timeout: cfg.send_timeout,
    };
    #[cfg(feature = "remote")]
    if let Some(remote) = &cfg.remote {
        let link = RemoteActorLink::connect(&RemoteActorConfig {
            link,
            remote: remote.clone(),
        })?;
        return drive(&link, a, shape, on_claimed);
    }
    drive(&ActorLink::connect(&link)?, a, shape, on_claimed)
}

/// The actor's loop over either transport: first weights, claim, then batches while it
/// holds credit, until the learner says stop or a signal does.
fn drive(
    link: &impl ActorTransport,
    a: &ActorArgs,
    shape: NetShape,
    on_claimed: impl FnOnce(&Claimed),
) -> Result<ActorReport, ActorError> {
    let layout = RecordLayout::of_env(a.env).map_err(ConfigError::Width)?;
    let mut net = QNetwork::init(shape.clone(), &mut seed::rng(a.seed, Stream::NetInit, 0));
    let mut acts = Activations::new(&shape, 1);
    let mut report = ActorReport::default();

    let first = link.wait_for_weights(&mut net)?;
    report.policy_version = first.version;
    report.weight_updates = 1;
    let claimed = link.claim(a.generation, a.batch_size, &shape)?;
    on_claimed(&claimed);
    report.generation = claimed.generation;
    let stream = actor_stream(a.index, claimed.generation);
    let mut rollout = if a.env.is_builtin() {
        let stepper = VecStepper::new(a.env, a.schedule, a.seed, stream, a.envs, &net)?
            .continuing_at(claimed.steps)
            .scored(a.scorer);
        Rollout::Gym(stepper, layout)
    } else {
        let stepper = SyntheticStepper::new(layout, a.schedule, a.seed, stream, a.envs)
            .continuing_at(claimed.steps)
            .scored(a.scorer);
        Rollout::Synthetic(stepper)
    };
    loop {
        let credit = match link
            .check_learner()
            .and_then(|()| link.wait_for_credit(report.batches_sent))
        {
            Err(LinkError::Interrupted) => {
                report.interrupted = true;
                break;
            }
            other => other?,
        };
        if credit == Credit::Stop {
            break;
        }
        // The newest weights, taken as the batch starts: publish -> use is the staleness.
        // (The initial weights' wait is process start-up, not staleness.)
        let mut staleness_ns = 0;
        match link.poll_weights(&mut net, report.policy_version)? {
            WeightsPoll::Stop => break,
            WeightsPoll::Applied(h) => {
                report.policy_version = h.version;
                report.weight_updates += 1;
                staleness_ns = monotonic_ns().saturating_sub(h.publish_time_ns);
            }
            WeightsPoll::Unchanged => {}
        }
        let mut header = BatchHeader {
            layout: LAYOUT_VERSION,
            kind: Kind::Data as u32,
            actor: a.index,
            generation: claimed.generation,
            seq: report.batches_sent,
            policy_version: report.policy_version,
            weight_staleness_ns: staleness_ns,
            count: a.batch_size as u32,
            ..BatchHeader::default()
        };
        let mut source = Acting {
            rollout: &mut rollout,
            net: &net,
            acts: &mut acts,
            failure: None,
        };
        let delivered = link.send_batch(a.batch_size, &mut header, &mut source)?;
        if let Some(e) = source.failure {
            return Err(e.into());
        }
        report.batches_sent += 1;
        report.env_steps = rollout.steps();
        report.rejected = rollout.rejected();
        if !delivered {
            report.batches_undelivered += 1;
        }
    }
    if report.interrupted {
        // The learner's death is the usual reason for the signal: say so.
        link.check_alive()?;
    }
    link.send_last(&BatchHeader {
        layout: LAYOUT_VERSION,
        actor: a.index,
        generation: claimed.generation,
        seq: report.batches_sent,
        env_steps: rollout.steps(),
        rejected: rollout.rejected(),
        ..BatchHeader::default()
    })?;
    Ok(report)
}
