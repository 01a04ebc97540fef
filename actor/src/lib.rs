//! The actor process: one CartPole-v1, its own epsilon schedule and seed, and a copy of the
//! Q-network. It writes transitions straight into loaned shared-memory batches for the
//! learner and applies newer weights as soon as they are published.

mod ports;

use dqn_common::clock::monotonic_ns;
use dqn_common::messages::{BatchHeader, LAYOUT_VERSION, MAX_ACTORS};
use dqn_common::seed::{self, Rng, Stream};
use dqn_common::{Activations, CartPole, CartPoleError, NetShape, QNetwork, Schedule, Transition};
use std::time::Duration;

pub use ports::Ports;

/// Everything one actor needs.
#[derive(Debug, Clone)]
pub struct ActorConfig {
    /// Run id of the learner to join.
    pub run: String,
    /// This actor's index (its identity in every message).
    pub index: u32,
    /// Incarnation in its slot, given by the learner (0 first, new for each respawn); its
    /// random streams derive from it so that a respawn does not replay its predecessor.
    pub generation: u32,
    /// Exploration schedule over this actor's own env steps.
    pub schedule: Schedule,
    /// Root seed; this actor's streams are derived from it and `index`.
    pub seed: u64,
    /// Transitions per batch.
    pub batch_size: usize,
    /// Hidden widths of the network (must match the learner's).
    pub hidden: Vec<usize>,
    /// How long to wait for the learner's services and first weights.
    pub connect_timeout: Duration,
    /// How long a full learner queue may block a send before the learner counts as gone.
    pub send_timeout: Duration,
}

/// Why an actor stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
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
    /// The learner died or stopped consuming.
    #[error("learner gone: {0}")]
    LearnerGone(String),
    /// A peer speaks another message layout or network shape.
    #[error("incompatible learner: {0}")]
    Incompatible(String),
    /// An iceoryx2 operation failed.
    #[error("iceoryx2 {what}: {detail}")]
    Ipc {
        /// The operation.
        what: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// The environment was misused (a bug, reported instead of hidden).
    #[error(transparent)]
    Env(#[from] CartPoleError),
    /// Bad configuration.
    #[error("invalid configuration: {0}")]
    Config(String),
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
}

/// Consecutive refused transitions after which the env counts as broken.
const MAX_CONSECUTIVE_REJECTS: u32 = 1000;

/// The stream index of actor `index` in incarnation `generation`: distinct for every pair.
fn stream_index(index: u32, generation: u32) -> u64 {
    u64::from(generation) * MAX_ACTORS as u64 + u64::from(index) + 1
}

/// The env loop of one actor, independent of transport.
struct Stepper {
    env: CartPole,
    obs: [f32; 4],
    reset_rng: Rng,
    explore_rng: Rng,
    schedule: Schedule,
    steps: u64,
    rejected: u64,
}

impl Stepper {
    fn new(cfg: &ActorConfig) -> Self {
        let stream = stream_index(cfg.index, cfg.generation);
        let mut env = CartPole::new();
        let mut reset_rng = seed::rng(cfg.seed, Stream::EnvReset, stream);
        let obs = env.reset(&mut reset_rng);
        Self {
            env,
            obs,
            reset_rng,
            explore_rng: seed::rng(cfg.seed, Stream::Explore, stream),
            schedule: cfg.schedule,
            steps: 0,
            rejected: 0,
        }
    }

    /// The next storable transition. One with a NaN or infinite value is counted and
    /// dropped, and its episode abandoned (the env is reset): it never reaches the learner.
    fn step(
        &mut self,
        net: &QNetwork,
        acts: &mut Activations,
    ) -> Result<Transition, CartPoleError> {
        for _ in 0..MAX_CONSECUTIVE_REJECTS {
            let t = self.step_once(net, acts)?;
            if t.is_valid() {
                return Ok(t);
            }
            self.rejected += 1;
            self.obs = self.env.reset(&mut self.reset_rng);
        }
        Err(CartPoleError::NonFinite(MAX_CONSECUTIVE_REJECTS))
    }

    /// One epsilon-greedy step; resets the env when the episode ends.
    fn step_once(
        &mut self,
        net: &QNetwork,
        acts: &mut Activations,
    ) -> Result<Transition, CartPoleError> {
        let epsilon = self.schedule.epsilon(self.steps);
        let action = net.epsilon_greedy(&self.obs, epsilon, &mut self.explore_rng, acts);
        let out = self.env.step(action)?;
        let t = Transition {
            obs: self.obs,
            next_obs: out.obs,
            action,
            reward: out.reward,
            terminated: u32::from(out.terminated),
            truncated: u32::from(out.truncated),
        };
        self.steps += 1;
        self.obs = if t.episode_end() {
            self.env.reset(&mut self.reset_rng)
        } else {
            out.obs
        };
        Ok(t)
    }
}

/// Acting in the env as the source of a batch.
struct Acting<'a> {
    stepper: &'a mut Stepper,
    net: &'a QNetwork,
    acts: &'a mut Activations,
    failure: Option<CartPoleError>,
}

impl ports::BatchSource for Acting<'_> {
    fn next(&mut self) -> Transition {
        self.stepper.step(self.net, self.acts).unwrap_or_else(|e| {
            self.failure.get_or_insert(e);
            Transition::default()
        })
    }

    fn finish(&mut self, header: &mut BatchHeader) {
        header.env_steps = self.stepper.steps;
        header.rejected = self.stepper.rejected;
        header.epsilon = self.stepper.schedule.epsilon(self.stepper.steps);
        header.send_time_ns = monotonic_ns();
    }
}

/// Runs one actor until the learner says stop.
pub fn run(cfg: &ActorConfig) -> Result<ActorReport, ActorError> {
    if cfg.batch_size == 0 {
        return Err(ActorError::Config("--batch-size must be >= 1".into()));
    }
    let shape = NetShape::cartpole(&cfg.hidden).map_err(|e| ActorError::Config(e.to_string()))?;
    let ports = Ports::connect(cfg)?;
    let mut net = QNetwork::init(shape.clone(), &mut seed::rng(cfg.seed, Stream::NetInit, 0));
    let mut acts = Activations::new(&shape, 1);
    let mut report = ActorReport::default();

    let first = ports.wait_for_weights(cfg, &mut net)?;
    report.policy_version = first.version;
    report.weight_updates = 1;
    // The initial weights' publish -> apply time is process start-up, not staleness.
    let mut staleness_ns = 0;
    let mut stepper = Stepper::new(cfg);
    loop {
        match ports.poll_weights(&mut net, report.policy_version)? {
            ports::WeightsPoll::Stop => break,
            ports::WeightsPoll::Applied(h) => {
                report.policy_version = h.version;
                report.weight_updates += 1;
                staleness_ns = monotonic_ns().saturating_sub(h.publish_time_ns);
            }
            ports::WeightsPoll::Unchanged => {}
        }
        ports.check_learner()?;
        if !ports.wait_for_credit(report.batches_sent, cfg.send_timeout)? {
            continue;
        }
        let mut header = BatchHeader {
            layout: LAYOUT_VERSION,
            actor: cfg.index,
            generation: cfg.generation,
            seq: report.batches_sent,
            policy_version: report.policy_version,
            weight_staleness_ns: staleness_ns,
            count: cfg.batch_size as u32,
            ..BatchHeader::default()
        };
        let mut source = Acting {
            stepper: &mut stepper,
            net: &net,
            acts: &mut acts,
            failure: None,
        };
        let delivered = ports.send_batch(cfg.batch_size, &mut header, &mut source)?;
        if let Some(e) = source.failure {
            return Err(e.into());
        }
        staleness_ns = 0;
        report.batches_sent += 1;
        report.env_steps = stepper.steps;
        report.rejected = stepper.rejected;
        if !delivered {
            report.batches_undelivered += 1;
        }
    }
    ports.send_last(&BatchHeader {
        layout: LAYOUT_VERSION,
        actor: cfg.index,
        generation: cfg.generation,
        seq: report.batches_sent,
        env_steps: stepper.steps,
        rejected: stepper.rejected,
        last: 1,
        ..BatchHeader::default()
    })?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(generation: u32) -> ActorConfig {
        ActorConfig {
            run: "test".into(),
            index: 1,
            generation,
            schedule: "const:1".parse().expect("schedule"),
            seed: 5,
            batch_size: 8,
            hidden: vec![8],
            connect_timeout: Duration::ZERO,
            send_timeout: Duration::ZERO,
        }
    }

    fn net() -> (QNetwork, Activations) {
        let shape = NetShape::cartpole(&[8]).expect("shape");
        let acts = Activations::new(&shape, 1);
        (
            QNetwork::init(shape, &mut seed::rng(0, Stream::NetInit, 0)),
            acts,
        )
    }

    #[test]
    fn a_non_finite_transition_is_counted_and_never_returned() {
        let (net, mut acts) = net();
        let mut s = Stepper::new(&config(0));
        s.env.set_state([f64::NAN, 0.0, 0.0, 0.0]);
        for _ in 0..50 {
            let t = s.step(&net, &mut acts).expect("steps");
            assert!(t.is_valid(), "{t:?}");
        }
        assert_eq!(s.rejected, 1);
        s.env.set_state([0.0, f64::INFINITY, 0.0, 0.0]);
        assert!(s.step(&net, &mut acts).expect("steps").is_valid());
        assert_eq!(s.rejected, 2);
    }

    #[test]
    fn a_respawned_actor_does_not_replay_its_predecessor() {
        let (net, mut acts) = net();
        let first: Vec<Transition> = {
            let mut s = Stepper::new(&config(0));
            (0..20)
                .map(|_| s.step(&net, &mut acts).expect("steps"))
                .collect()
        };
        let again: Vec<Transition> = {
            let mut s = Stepper::new(&config(0));
            (0..20)
                .map(|_| s.step(&net, &mut acts).expect("steps"))
                .collect()
        };
        let respawned: Vec<Transition> = {
            let mut s = Stepper::new(&config(1));
            (0..20)
                .map(|_| s.step(&net, &mut acts).expect("steps"))
                .collect()
        };
        assert_eq!(first, again);
        assert_ne!(first, respawned);
    }
}
