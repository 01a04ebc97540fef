//! `learner qlearn`: the tabular Q-learning baseline.

use crate::rundir::RunDir;
use crate::tabular::{self, EpisodeRecord, QLearnConfig};
use dqn_common::Schedule;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Instant;

/// Flags of `learner qlearn`.
#[derive(Debug, clap::Args)]
pub struct QLearnArgs {
    /// Episodes to run.
    #[arg(long, default_value_t = 10_000)]
    episodes: u64,
    /// Epsilon schedule over global env steps (exp:B, linear:T, log:K, inverse:C, sin:B:W,
    /// const:E, with optional ,min=F).
    #[arg(long, default_value = "exp:0.9999")]
    schedule: Schedule,
    /// Root seed of every random stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Learning rate of the Bellman update, in (0, 1].
    #[arg(long, default_value_t = 0.1)]
    alpha: f64,
    /// Discount factor, in [0, 1].
    #[arg(long, default_value_t = 0.99)]
    gamma: f64,
    /// Bins per state component (x, x_dot, theta, theta_dot).
    #[arg(long, value_delimiter = ',', default_value = "1,1,6,12")]
    bins: Vec<usize>,
    /// Clip range LO:HI per state component, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_parser = super::parse_range,
        default_value = "-2.4:2.4,-3:3,-0.2095:0.2095,-0.8727:0.8727"
    )]
    ranges: Vec<(f64, f64)>,
    /// Run directory (default: runs/qlearn-seed<S>-<time>).
    #[arg(long)]
    out: Option<PathBuf>,
}

impl QLearnArgs {
    fn validate(self) -> Result<(QLearnConfig, PathBuf), crate::Error> {
        if self.episodes == 0 {
            return Err(crate::Error::Config("--episodes must be >= 1".into()));
        }
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(crate::Error::Config(format!(
                "--alpha {} must be in (0, 1]",
                self.alpha
            )));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(crate::Error::Config(format!(
                "--gamma {} must be in [0, 1]",
                self.gamma
            )));
        }
        // Checks bins and ranges now, before a run directory is made.
        tabular::Discretiser::new(&self.bins, &self.ranges)?;
        let out = self
            .out
            .unwrap_or_else(|| RunDir::default_path("qlearn", self.seed));
        let cfg = QLearnConfig {
            episodes: self.episodes,
            schedule: self.schedule,
            alpha: self.alpha,
            gamma: self.gamma,
            bins: self.bins,
            ranges: self.ranges,
            seed: self.seed,
        };
        Ok((cfg, out))
    }
}

/// Summary of a tabular run, written as `metrics.json`.
#[derive(Debug, serde::Serialize)]
struct QLearnSummary {
    episodes: u64,
    env_steps: u64,
    wall_seconds: f64,
    final_mean_return_100: f64,
    best_mean_return_100: f64,
    solved: bool,
    episodes_to_solve: Option<u64>,
}

pub(super) fn run(args: QLearnArgs) -> Result<(), crate::Error> {
    let (cfg, out) = args.validate()?;
    let dir = RunDir::create(&out)?;
    dir.write_json("config.json", &cfg)?;
    let mut csv = dir.csv("episodes.csv", &["episode", "return", "length", "epsilon"])?;
    let bar = crate::progress::bar(cfg.episodes, "episodes");
    let start = Instant::now();
    let mut window: VecDeque<f64> = VecDeque::with_capacity(100);
    let mut sum = 0.0;
    let mut env_steps = 0;
    let mut best = f64::MIN;
    let mut solved_at = None;
    tabular::run(&cfg, |r: &EpisodeRecord| {
        csv.row(&[&r.episode, &r.ret, &r.length, &r.epsilon])?;
        env_steps += u64::from(r.length);
        window.push_back(r.ret);
        sum += r.ret;
        if window.len() > 100 {
            sum -= window.pop_front().unwrap_or(0.0);
        }
        let mean = sum / window.len() as f64;
        if window.len() == 100 {
            best = best.max(mean);
            if mean >= 475.0 && solved_at.is_none() {
                solved_at = Some(r.episode + 1);
            }
        }
        bar.inc(1);
        if r.episode.is_multiple_of(50) {
            bar.set_message(format!("mean100 {mean:.1} eps {:.3}", r.epsilon));
        }
        Ok(())
    })?;
    csv.flush()?;
    bar.finish_and_clear();
    let summary = QLearnSummary {
        episodes: cfg.episodes,
        env_steps,
        wall_seconds: start.elapsed().as_secs_f64(),
        final_mean_return_100: sum / window.len().max(1) as f64,
        best_mean_return_100: if best == f64::MIN {
            sum / window.len().max(1) as f64
        } else {
            best
        },
        solved: solved_at.is_some(),
        episodes_to_solve: solved_at,
    };
    dir.write_json("metrics.json", &summary)?;
    println!(
        "tabular Q-learning, schedule {}, seed {}",
        cfg.schedule, cfg.seed
    );
    println!("  episodes               {}", summary.episodes);
    println!("  env steps              {}", summary.env_steps);
    println!("  wall seconds           {:.2}", summary.wall_seconds);
    println!(
        "  final mean return/100  {:.1}",
        summary.final_mean_return_100
    );
    println!(
        "  best mean return/100   {:.1}",
        summary.best_mean_return_100
    );
    match summary.episodes_to_solve {
        Some(e) => println!("  solved (mean100 >= 475) after {e} episodes"),
        None => println!("  not solved (mean100 never reached 475)"),
    }
    println!("  run directory          {}", dir.path().display());
    Ok(())
}
