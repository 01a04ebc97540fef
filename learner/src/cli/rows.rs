//! The config every timed `bench pipeline` row starts from, for the actor-set rows and
//! the width rows alike, and how a row that does not validate is reported.

use super::Error;
use super::flags::flag_of;
use crate::config::{ConfigError, Engine, Field, Preset, TrainConfig};
use dqn_env::EnvId;

/// The config every timed row starts from: `env`'s default preset on the ipc engine
/// with `actors` local actors, ended by `seconds` alone (no env-step budget, no
/// evaluation on the way, one final episode).
pub(super) fn timed_row(
    env: EnvId,
    actors: usize,
    actor_batch: usize,
    envs_per_actor: usize,
    seconds: f64,
) -> TrainConfig {
    let mut cfg: TrainConfig = Preset::Default.config(env);
    cfg.hyper.engine = Engine::Ipc;
    cfg.ipc.actors = actors;
    cfg.ipc.actor_batch = actor_batch;
    cfg.ipc.envs_per_actor = envs_per_actor;
    cfg.budget.max_env_steps = crate::config::MAX_STEPS;
    cfg.budget.max_seconds = Some(seconds);
    cfg.hyper.eval_every = crate::config::MAX_STEPS;
    cfg.hyper.final_eval_episodes = 1;
    cfg
}

/// A row's config that does not validate, as a usage error naming the bench's flags.
pub(super) fn row_usage(e: ConfigError) -> Error {
    Error::Usage(e.describe(&|f| match f {
        Field::MaxSeconds => "--seconds".into(),
        other => flag_of(other),
    }))
}
