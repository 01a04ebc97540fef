//! `actor`: join a running learner's run and stream transitions to it until told to stop.

use anyhow::Context;
use clap::Parser;
use dqn_common::Schedule;
use std::process::ExitCode;
use std::time::Duration;

/// One actor process of a learner run.
#[derive(Debug, Parser)]
#[command(name = "actor", version, about, allow_negative_numbers = true)]
struct Args {
    /// Run id of the learner to join (printed by `learner train`).
    #[arg(long)]
    run: String,
    /// This actor's index, unique within the run.
    #[arg(long)]
    index: u32,
    /// Incarnation in its slot (the learner gives each respawn a new one).
    #[arg(long, default_value_t = 0)]
    generation: u32,
    /// Epsilon schedule over this actor's env steps.
    #[arg(long, default_value = "linear:4000,end=0.02")]
    schedule: Schedule,
    /// Root seed of the run (the actor's streams derive from it and the index).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Transitions per batch.
    #[arg(long, default_value_t = 64)]
    batch_size: usize,
    /// Hidden widths of the network; must match the learner's.
    #[arg(long, value_delimiter = ',', default_value = "64,64")]
    hidden: Vec<usize>,
    /// Seconds to wait for the learner to appear.
    #[arg(long, default_value_t = 10.0)]
    connect_timeout: f64,
    /// Seconds a send may wait on a full learner queue before the learner counts as gone.
    #[arg(long, default_value_t = 5.0)]
    send_timeout: f64,
}

fn seconds(flag: &str, v: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(v)
        .with_context(|| format!("{flag} {v} must be a number of seconds >= 0"))
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let args = Args::parse();
    let cfg = match (
        seconds("--connect-timeout", args.connect_timeout),
        seconds("--send-timeout", args.send_timeout),
    ) {
        (Ok(connect_timeout), Ok(send_timeout)) => actor::ActorConfig {
            run: args.run,
            index: args.index,
            generation: args.generation,
            schedule: args.schedule,
            seed: args.seed,
            batch_size: args.batch_size,
            hidden: args.hidden,
            connect_timeout,
            send_timeout,
        },
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    match actor::run(&cfg) {
        Ok(r) => {
            eprintln!(
                "actor {}: {} batches sent ({} undelivered), {} env steps ({} transitions refused as non-finite), {} weight updates, last policy version {}",
                cfg.index,
                r.batches_sent,
                r.batches_undelivered,
                r.env_steps,
                r.rejected,
                r.weight_updates,
                r.policy_version
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("actor {}: error: {e}", cfg.index);
            ExitCode::from(if matches!(e, actor::ActorError::Config(_)) {
                2
            } else {
                1
            })
        }
    }
}
