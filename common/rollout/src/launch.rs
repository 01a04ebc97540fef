//! How a learner starts an actor process: the actor binary's command line, written here
//! once for both sides (the actor parses exactly these flags).

use crate::schedule::Schedule;
use crate::score::Scorer;
use dqn_env::EnvId;

/// What a spawned actor is told on its command line.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorArgs {
    /// Run id of the learner.
    pub run: String,
    /// Actor slot.
    pub index: u32,
    /// Incarnation in the slot, reserved for it by the learner.
    pub generation: u32,
    /// The environment to step.
    pub env: EnvId,
    /// Exploration schedule.
    pub schedule: Schedule,
    /// Root seed of the run.
    pub seed: u64,
    /// Transitions per batch.
    pub batch_size: usize,
    /// Hidden widths of the network.
    pub hidden: Vec<usize>,
    /// Environments the actor steps together (1..=[`crate::MAX_ENVS_PER_ACTOR`]).
    pub envs: usize,
    /// The network has a dueling head.
    pub dueling: bool,
    /// Scores every step's priority (None: sends them unscored).
    pub scorer: Option<Scorer>,
}

impl ActorArgs {
    /// The argument vector (without the program name).
    pub fn to_args(&self) -> Vec<String> {
        let hidden: Vec<String> = self.hidden.iter().map(ToString::to_string).collect();
        [
            ("--run", self.run.clone()),
            ("--index", self.index.to_string()),
            ("--generation", self.generation.to_string()),
            ("--env", self.env.to_string()),
            ("--schedule", self.schedule.to_string()),
            ("--seed", self.seed.to_string()),
            ("--batch-size", self.batch_size.to_string()),
            ("--hidden", hidden.join(",")),
            ("--envs-per-actor", self.envs.to_string()),
        ]
        .into_iter()
        .flat_map(|(flag, value)| [flag.to_string(), value])
        .chain(self.dueling.then(|| "--dueling".to_string()))
        .chain(
            self.scorer
                .iter()
                .flat_map(|s| ["--priority-gamma".to_string(), s.gamma.to_string()]),
        )
        .collect()
    }
}
