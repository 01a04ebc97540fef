//! Validation: every value of a [`TrainConfig`] checked before anything runs, the error
//! naming the field at fault.

use super::types::*;
use super::{ConfigError, Field, Rule, memory};
use crate::replay::MAX_TERMINAL_RESERVE;
use dqn_env::EnvId;

fn at_least(field: Field, v: u64, min: u64) -> Result<(), ConfigError> {
    if v < min {
        return Err(ConfigError::new(field, v, Rule::AtLeast(min)));
    }
    Ok(())
}

fn between(field: Field, v: u64, min: u64, max: u64) -> Result<(), ConfigError> {
    at_least(field, v, min)?;
    if v > max {
        return Err(ConfigError::new(field, v, Rule::AtMost(max)));
    }
    Ok(())
}

fn unit(field: Field, v: f64) -> Result<(), ConfigError> {
    if !(0.0..=1.0).contains(&v) {
        return Err(ConfigError::new(field, v, Rule::Within("in [0, 1]")));
    }
    Ok(())
}

fn seconds(field: Field, v: f64, max: f64) -> Result<(), ConfigError> {
    if !(v.is_finite() && v > 0.0 && v <= max) {
        let range = if max == MAX_SECONDS {
            "a number of seconds in (0, 1e7]"
        } else {
            "a number of seconds in (0, 86400]"
        };
        return Err(ConfigError::new(field, v, Rule::Within(range)));
    }
    Ok(())
}

impl TrainConfig {
    /// Checks every value, then the memory the run will need against what the machine
    /// has; the error names the field at fault (for memory, the largest consumer).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let (h, b, ipc) = (&self.hyper, &self.budget, &self.ipc);
        if h.hidden.is_empty() || h.hidden.contains(&0) {
            return Err(ConfigError::new(
                Field::Hidden,
                format!("{:?}", h.hidden),
                Rule::Other("give one or more widths >= 1".into()),
            ));
        }
        let shape = h.net_shape().map_err(|e| {
            ConfigError::new(
                Field::Hidden,
                format!("{:?}", h.hidden),
                Rule::Other(e.to_string()),
            )
        })?;
        if !(h.learning_rate.is_finite() && h.learning_rate > 0.0) {
            return Err(ConfigError::new(
                Field::LearningRate,
                h.learning_rate,
                Rule::Within("finite and > 0"),
            ));
        }
        if !(h.solved_lr_scale > 0.0 && h.solved_lr_scale <= 1.0) {
            return Err(ConfigError::new(
                Field::SolvedLrScale,
                h.solved_lr_scale,
                Rule::Within("in (0, 1]"),
            ));
        }
        unit(Field::Gamma, f64::from(h.gamma))?;
        between(Field::NStep, h.n_step, 1, u64::from(dqn_wire::MAX_N_STEP))?;
        between(
            Field::BatchSize,
            h.batch_size as u64,
            1,
            MAX_BATCH_SIZE as u64,
        )?;
        at_least(Field::BufferSize, h.buffer_size as u64, 1)?;
        for (field, v) in [
            (Field::TrainFrequency, h.train_frequency),
            (Field::TargetUpdate, h.target_update),
            (Field::MaxEnvSteps, b.max_env_steps),
            (Field::EvalEvery, h.eval_every),
            (Field::WeightsEvery, ipc.weights_every),
        ] {
            between(field, v, 1, MAX_STEPS)?;
        }
        between(Field::LearningStarts, h.learning_starts, 0, MAX_STEPS)?;
        between(
            Field::GradientSteps,
            h.gradient_steps,
            1,
            MAX_GRADIENT_STEPS,
        )?;
        for (field, v) in [
            (Field::EvalEpisodes, h.eval_episodes),
            (Field::FinalEvalEpisodes, h.final_eval_episodes),
        ] {
            between(field, v as u64, 1, MAX_EVAL_EPISODES as u64)?;
        }
        if h.batch_size > h.buffer_size {
            return Err(ConfigError::new(
                Field::BatchSize,
                h.batch_size,
                Rule::NotAbove(Field::BufferSize, h.buffer_size.to_string()),
            ));
        }
        if !(h.tau > 0.0 && h.tau <= 1.0) {
            return Err(ConfigError::new(
                Field::Tau,
                h.tau,
                Rule::Within("in (0, 1]"),
            ));
        }
        if let Some(m) = h.max_grad_norm
            && !(m.is_finite() && m > 0.0 && m <= MAX_GRAD_NORM)
        {
            return Err(ConfigError::new(
                Field::MaxGradNorm,
                m,
                Rule::Within("in (0, 1e9]"),
            ));
        }
        if !(0.0..=MAX_TERMINAL_RESERVE).contains(&h.terminal_reserve) {
            return Err(ConfigError::new(
                Field::TerminalReserve,
                h.terminal_reserve,
                Rule::Within("in [0, 0.5]"),
            ));
        }
        unit(Field::PerAlpha, h.per.alpha)?;
        unit(Field::PerBeta0, h.per.beta0)?;
        if let Some(n) = b.checkpoint_every {
            between(Field::CheckpointEvery, n, 1, MAX_STEPS)?;
        }
        if let Some(n) = b.max_episodes {
            between(Field::MaxEpisodes, n, 1, MAX_STEPS)?;
        }
        if let Some(s) = b.max_seconds {
            seconds(Field::MaxSeconds, s, MAX_SECONDS)?;
        }
        between(
            Field::LearnerThreads,
            b.learner_threads as u64,
            1,
            crate::trainer::MAX_THREADS as u64,
        )?;
        let all = dqn_wire::MAX_ACTORS as u64;
        between(Field::JoinSlots, ipc.join_slots as u64, 0, all)?;
        let most = all - ipc.join_slots as u64;
        between(Field::Actors, ipc.actors as u64, 0, most)?;
        between(
            Field::RemoteActors,
            ipc.remote_actors as u64,
            0,
            most - ipc.actors as u64,
        )?;
        self.check_remote()?;
        if self.hyper.engine == Engine::Ipc && self.actor_slots() == 0 {
            return Err(ConfigError::new(
                Field::JoinSlots,
                0,
                Rule::Other(
                    "the run would have no actor slot: give --actors, --remote-actors (with --listen) or --join-slots".into(),
                ),
            ));
        }
        self.check_external()?;
        self.check_synthetic()?;
        between(
            Field::ActorBatch,
            ipc.actor_batch as u64,
            1,
            MAX_ACTOR_BATCH as u64,
        )?;
        between(
            Field::EnvsPerActor,
            ipc.envs_per_actor as u64,
            1,
            dqn_rollout::MAX_ENVS_PER_ACTOR as u64,
        )?;
        // Transition i of a batch belongs to env lane i % K: a batch holds whole rounds.
        if !ipc.actor_batch.is_multiple_of(ipc.envs_per_actor) {
            return Err(ConfigError::new(
                Field::ActorBatch,
                ipc.actor_batch,
                Rule::MultipleOf(Field::EnvsPerActor, ipc.envs_per_actor.to_string()),
            ));
        }
        between(
            Field::QueueDepth,
            ipc.queue_depth as u64,
            2,
            MAX_QUEUE_DEPTH as u64,
        )?;
        at_least(Field::CreditWindow, ipc.credit_window, 1)?;
        if ipc.queue_depth as u64 <= ipc.credit_window {
            return Err(ConfigError::new(
                Field::QueueDepth,
                ipc.queue_depth,
                Rule::Above(Field::CreditWindow, ipc.credit_window.to_string()),
            ));
        }
        between(
            Field::RateErrorBuffer,
            ipc.rate_error_buffer,
            0,
            MAX_LAG_UPDATES,
        )?;
        between(Field::CreditLead, ipc.credit_lead, 0, MAX_LAG_UPDATES)?;
        between(
            Field::ActorRestarts,
            u64::from(ipc.actor_restarts),
            0,
            u64::from(MAX_RESTARTS),
        )?;
        seconds(
            Field::ActorStallTimeout,
            ipc.stall_timeout,
            MAX_STALL_SECONDS,
        )?;
        seconds(Field::WaitTimeout, ipc.wait_timeout, MAX_STALL_SECONDS)?;
        if ipc.wait_for_actors > self.actor_slots() {
            return Err(ConfigError::new(
                Field::WaitForActors,
                ipc.wait_for_actors,
                Rule::AtMost(self.actor_slots() as u64),
            ));
        }
        if !ipc.actor_schedules.is_empty() && ipc.actor_schedules.len() != ipc.actors {
            return Err(ConfigError::new(
                Field::ActorSchedule,
                ipc.actor_schedules.len(),
                Rule::OnePer(Field::Actors, ipc.actors.to_string()),
            ));
        }
        if let Some(run) = &ipc.run_id
            && let Err(e) = dqn_wire::validate_run_id(run)
        {
            return Err(ConfigError::new(
                Field::RunId,
                run,
                Rule::Other(e.to_string()),
            ));
        }
        self.check_memory(&shape)
    }

    /// Remote actors need a listening learner of the ipc engine, a usable endpoint and a
    /// lease in bounds.
    fn check_remote(&self) -> Result<(), ConfigError> {
        let ipc = &self.ipc;
        let lease = std::time::Duration::try_from_secs_f64(ipc.lease).ok();
        let lease_ok = lease.and_then(|l| dqn_wire::remote::check_lease(l).err());
        if lease.is_none() || lease_ok.is_some() {
            return Err(ConfigError::new(
                Field::Lease,
                ipc.lease,
                Rule::Other(lease_ok.unwrap_or_else(|| "give a number of seconds".into())),
            ));
        }
        let tls = [
            (Field::TlsCa, &ipc.tls_ca),
            (Field::TlsCert, &ipc.tls_cert),
            (Field::TlsKey, &ipc.tls_key),
        ];
        if tls.iter().any(|(_, p)| p.is_some())
            && let Some((field, _)) = tls.iter().find(|(_, p)| p.is_none())
        {
            return Err(ConfigError::new(
                *field,
                "none",
                Rule::Other("TLS needs all three of --tls-ca, --tls-cert and --tls-key".into()),
            ));
        }
        let Some(endpoint) = &ipc.listen else {
            if let Some(path) = &ipc.run_secret_file {
                return Err(ConfigError::new(
                    Field::RunSecretFile,
                    path.display(),
                    Rule::Other("a run secret is for a learner that listens (--listen)".into()),
                ));
            }
            if let Some((field, Some(path))) = tls.iter().find(|(_, p)| p.is_some()) {
                return Err(ConfigError::new(
                    *field,
                    path.display(),
                    Rule::Other(
                        "TLS files are for a learner that listens (--listen quic/HOST:PORT)".into(),
                    ),
                ));
            }
            if ipc.remote_actors > 0 {
                return Err(ConfigError::new(
                    Field::RemoteActors,
                    ipc.remote_actors,
                    Rule::Other(
                        "remote actors join over Zenoh: give the endpoint to listen on (--listen)"
                            .into(),
                    ),
                ));
            }
            return Ok(());
        };
        if !dqn_wire::remote::AVAILABLE {
            return Err(ConfigError::new(
                Field::Listen,
                endpoint,
                Rule::Other(
                    "this learner is built without remote actors (the remote feature)".into(),
                ),
            ));
        }
        if let Err(e) = dqn_wire::remote::check_endpoint(endpoint, true) {
            return Err(ConfigError::new(Field::Listen, endpoint, Rule::Other(e)));
        }
        if let Err(e) = dqn_wire::remote::check_security(endpoint, ipc.tls().as_ref()) {
            let field = if e.starts_with("--tls-cert") {
                Field::TlsCert
            } else if e.starts_with("--tls-key") {
                Field::TlsKey
            } else if e.starts_with("--tls-ca") {
                Field::TlsCa
            } else {
                Field::Listen
            };
            return Err(ConfigError::new(field, endpoint, Rule::Other(e)));
        }
        if self.hyper.engine != Engine::Ipc {
            return Err(ConfigError::new(
                Field::Listen,
                endpoint,
                Rule::Other("remote actors feed the ipc engine: use it".into()),
            ));
        }
        if ipc.remote_actors == 0 {
            return Err(ConfigError::new(
                Field::RemoteActors,
                0,
                Rule::Other(
                    "a learner that listens (--listen) needs at least 1 remote actor slot".into(),
                ),
            ));
        }
        Ok(())
    }

    /// An external env is fed by actors joined by hand only, and the learner cannot
    /// evaluate it: the ipc engine, no spawned actors, no stop on solving.
    fn check_external(&self) -> Result<(), ConfigError> {
        let (h, ipc) = (&self.hyper, &self.ipc);
        let EnvId::External {
            obs_dim,
            num_actions,
        } = h.env
        else {
            return Ok(());
        };
        if let Err(e) = EnvId::external(obs_dim, num_actions) {
            return Err(ConfigError::new(
                Field::Engine,
                h.engine.name(),
                Rule::Other(e.to_string()),
            ));
        }
        let why = "an external env is stepped only by actors joined by hand";
        if h.engine != Engine::Ipc {
            return Err(ConfigError::new(
                Field::Engine,
                h.engine.name(),
                Rule::Other(format!("{why}: use the ipc engine")),
            ));
        }
        if ipc.actors != 0 {
            return Err(ConfigError::new(
                Field::Actors,
                ipc.actors,
                Rule::Other(format!(
                    "{why}: give 0 (the learner's actors cannot step it)"
                )),
            ));
        }
        if self.budget.until_solved {
            return Err(ConfigError::new(
                Field::UntilSolved,
                true,
                Rule::Other(format!(
                    "{why}; the learner cannot evaluate it, so no return counts as solved"
                )),
            ));
        }
        Ok(())
    }

    /// A synthetic env is stepped by the run's Rust actors, not by the learner: the ipc
    /// engine, no stop on solving (its width was checked where it was named).
    fn check_synthetic(&self) -> Result<(), ConfigError> {
        let h = &self.hyper;
        let EnvId::Synthetic { obs_dim } = h.env else {
            return Ok(());
        };
        if let Err(e) = EnvId::synthetic(obs_dim) {
            return Err(ConfigError::new(
                Field::Engine,
                h.engine.name(),
                Rule::Other(e.to_string()),
            ));
        }
        let why = "a synthetic env is stepped by the run's Rust actors, not by the learner";
        if h.engine != Engine::Ipc {
            return Err(ConfigError::new(
                Field::Engine,
                h.engine.name(),
                Rule::Other(format!("{why}: use the ipc engine")),
            ));
        }
        if self.budget.until_solved {
            return Err(ConfigError::new(
                Field::UntilSolved,
                true,
                Rule::Other(format!("{why}; no return counts as solved")),
            ));
        }
        Ok(())
    }

    /// Refuses a run whose estimated memory is more than is available, naming its
    /// largest consumer.
    fn check_memory(&self, shape: &dqn_nn::NetShape) -> Result<(), ConfigError> {
        let parts = memory::estimate(self, shape);
        let needs = memory::total(&parts);
        let Err(e) = dqn_os::memory::ensure(needs) else {
            return Ok(());
        };
        let mut top: Vec<&memory::Part> = parts.iter().filter(|p| p.bytes > 0).collect();
        top.sort_by_key(|p| std::cmp::Reverse(p.bytes));
        let detail = top
            .iter()
            .take(3)
            .map(|p| format!("{} {}", p.what, dqn_os::memory::human(p.bytes)))
            .collect::<Vec<_>>()
            .join(", ");
        let biggest = top.first().copied().unwrap_or(&parts[0]);
        Err(ConfigError::new(
            biggest.field,
            &biggest.value,
            Rule::Memory {
                detail: format!("{e} ({detail})"),
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_name_their_field() {
        let mut c = Preset::Default.config(EnvId::CartPole);
        c.hyper.batch_size = c.hyper.buffer_size + 1;
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, Field::BatchSize);
        assert_eq!(
            e.to_string(),
            "batch_size 20001 is larger than buffer_size 20000"
        );
        for (reserve, scale, field) in [
            (0.6, 0.1, Field::TerminalReserve),
            (f64::NAN, 0.1, Field::TerminalReserve),
            (0.05, 0.0, Field::SolvedLrScale),
            (0.05, 1.5, Field::SolvedLrScale),
            (0.05, f32::NAN, Field::SolvedLrScale),
        ] {
            let mut c = Preset::Default.config(EnvId::CartPole);
            (c.hyper.terminal_reserve, c.hyper.solved_lr_scale) = (reserve, scale);
            assert_eq!(c.validate().unwrap_err().field, field, "{reserve} {scale}");
        }
        let mut c = Preset::Default.config(EnvId::CartPole);
        c.hyper.gradient_steps = 0;
        assert_eq!(c.validate().unwrap_err().field, Field::GradientSteps);
        let mut c = Preset::Default.config(EnvId::CartPole);
        c.hyper.per.alpha = 2.0;
        assert_eq!(c.validate().unwrap_err().field, Field::PerAlpha);
    }

    #[test]
    fn listening_needs_the_remote_transport_in_the_build() {
        let mut c = Preset::Default.config(EnvId::CartPole);
        c.ipc.listen = Some("tcp/127.0.0.1:7447".into());
        c.ipc.remote_actors = 1;
        let refused = c.validate().err().map(|e| e.to_string());
        if dqn_wire::remote::AVAILABLE {
            assert_eq!(refused, None);
        } else {
            let e = refused.expect("refused");
            assert!(e.contains("without remote actors"), "{e}");
        }
    }
}
