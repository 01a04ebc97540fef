//! What a DQN run writes as it goes (episodes.csv, evals.csv, the progress bar) and the
//! metrics it ends with (metrics.json and the printed summary).

use crate::config::{SOLVED_RETURN, TrainConfig};
use crate::engine::eval::{EvalResult, evaluate};
use crate::metrics::Percentiles;
use crate::progress::Progress;
use crate::rundir::{CsvWriter, RunDir};
use dqn_common::QNetwork;
use indicatif::ProgressBar;
use std::collections::VecDeque;
use std::time::Instant;

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The env-step or episode budget was used up.
    Budget,
    /// An evaluation solved the task and `until_solved` was set.
    Solved,
    /// The wall-clock budget was used up.
    TimeLimit,
    /// A termination signal (Ctrl-C, SIGTERM) arrived.
    Interrupted,
}

/// The end-of-run metrics, written as `metrics.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunMetrics {
    /// Why the run ended.
    pub stop_reason: StopReason,
    /// Some evaluation reached a mean return >= 475.
    pub solved: bool,
    /// Env steps taken.
    pub env_steps: u64,
    /// Gradient steps taken.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Wall-clock seconds of the run (evaluations included).
    pub wall_seconds: f64,
    /// Wall-clock seconds spent in periodic greedy evaluations.
    pub eval_seconds: f64,
    /// Env steps at the first solving evaluation.
    pub env_steps_to_solve: Option<u64>,
    /// Training episodes finished at the first solving evaluation.
    pub episodes_to_solve: Option<u64>,
    /// Wall seconds at the first solving evaluation.
    pub seconds_to_solve: Option<f64>,
    /// Mean return of the final greedy evaluation.
    pub final_eval_mean_return: f64,
    /// Episodes in the final evaluation.
    pub final_eval_episodes: usize,
    /// Gradient steps per wall second.
    pub updates_per_second: f64,
    /// Env steps per wall second.
    pub env_steps_per_second: f64,
    /// Latency of one gradient step, in microseconds.
    pub train_step: Percentiles,
    /// Latency of drawing one batch, in microseconds.
    pub replay_sample: Percentiles,
    /// Latency of one batch's priority update, in microseconds (PER only).
    pub replay_update: Percentiles,
}

/// Writes rows and the progress bar while a run goes.
#[derive(Debug)]
pub struct Recorder {
    episodes_csv: CsvWriter,
    evals_csv: CsvWriter,
    bar: ProgressBar,
    start: Instant,
    recent: VecDeque<f64>,
    episodes: u64,
    evals: u64,
    solved_at: Option<Solved>,
    eval_seconds: f64,
}

/// What a recorder has counted, for checkpoints.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecorderState {
    /// Rows in episodes.csv.
    pub episodes: u64,
    /// Rows in evals.csv.
    pub evals: u64,
    /// Returns of the latest episodes (the live mean).
    pub recent: Vec<f64>,
    /// The first solving evaluation.
    pub solved_at: Option<Solved>,
    /// Seconds spent in evaluations.
    pub eval_seconds: f64,
    /// Seconds since the run started.
    pub elapsed_seconds: f64,
}

const EPISODES_HEADER: [&str; 6] = [
    "episode",
    "env_step",
    "return",
    "length",
    "epsilon",
    "wall_seconds",
];
const EVALS_HEADER: [&str; 6] = [
    "env_step",
    "updates",
    "mean_return",
    "min_return",
    "max_return",
    "wall_seconds",
];

/// Where a run stood at its first solving evaluation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Solved {
    /// Env steps taken.
    pub env_steps: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Wall seconds since the start.
    pub seconds: f64,
}

impl Recorder {
    /// Opens the CSVs in `dir` and, if shown, a bar over `max_env_steps`.
    pub fn new(dir: &RunDir, max_env_steps: u64, progress: Progress) -> std::io::Result<Self> {
        Ok(Self {
            episodes_csv: dir.csv("episodes.csv", &EPISODES_HEADER)?,
            evals_csv: dir.csv("evals.csv", &EVALS_HEADER)?,
            bar: progress.bar(max_env_steps, "env steps"),
            start: Instant::now(),
            recent: VecDeque::with_capacity(10),
            episodes: 0,
            evals: 0,
            solved_at: None,
            eval_seconds: 0.0,
        })
    }

    /// Continues a checkpointed run in `dir`: rows written after the checkpoint are cut
    /// from the CSVs, which are then appended to.
    pub fn resume(
        dir: &RunDir,
        max_env_steps: u64,
        progress: Progress,
        s: &RecorderState,
    ) -> std::io::Result<Self> {
        let elapsed = std::time::Duration::from_secs_f64(s.elapsed_seconds.max(0.0));
        Ok(Self {
            episodes_csv: dir.csv_continue("episodes.csv", &EPISODES_HEADER, s.episodes)?,
            evals_csv: dir.csv_continue("evals.csv", &EVALS_HEADER, s.evals)?,
            bar: progress.bar(max_env_steps, "env steps"),
            start: Instant::now()
                .checked_sub(elapsed)
                .unwrap_or_else(Instant::now),
            recent: s.recent.iter().copied().collect(),
            episodes: s.episodes,
            evals: s.evals,
            solved_at: s.solved_at,
            eval_seconds: s.eval_seconds,
        })
    }

    /// What has been counted so far; flushes the CSVs so that they hold every counted row.
    pub fn state(&mut self) -> std::io::Result<RecorderState> {
        self.episodes_csv.flush()?;
        self.evals_csv.flush()?;
        Ok(RecorderState {
            episodes: self.episodes,
            evals: self.evals,
            recent: self.recent.iter().copied().collect(),
            solved_at: self.solved_at,
            eval_seconds: self.eval_seconds,
            elapsed_seconds: self.elapsed(),
        })
    }

    /// Seconds since the run started.
    pub fn elapsed(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Episodes recorded.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Where the run stood at its first solving evaluation.
    pub fn solved_at(&self) -> Option<Solved> {
        self.solved_at
    }

    /// Records one finished training episode.
    pub fn episode(
        &mut self,
        env_step: u64,
        ret: f64,
        length: u32,
        epsilon: f64,
    ) -> std::io::Result<()> {
        let wall = self.elapsed();
        self.episodes_csv.row(&[
            &self.episodes,
            &env_step,
            &ret,
            &length,
            &epsilon,
            &format_args!("{wall:.4}"),
        ])?;
        self.episodes += 1;
        if self.recent.len() == 10 {
            self.recent.pop_front();
        }
        self.recent.push_back(ret);
        Ok(())
    }

    /// Updates the bar to `env_step` with live figures.
    pub fn tick(&mut self, env_step: u64, epsilon: f64, updates: u64) {
        self.bar.set_position(env_step);
        let recent = self.recent.iter().sum::<f64>() / self.recent.len().max(1) as f64;
        let ups = updates as f64 / self.elapsed().max(1e-9);
        self.bar.set_message(format!(
            "ep {} ret10 {recent:.0} eps {epsilon:.3} upd/s {ups:.0}",
            self.episodes
        ));
    }

    /// Prints a line above the progress bar.
    pub fn println(&self, line: String) {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    /// Seconds spent in periodic evaluations so far.
    pub fn eval_seconds(&self) -> f64 {
        self.eval_seconds
    }

    /// Runs one periodic evaluation of `net` (timed) and records it; returns true when it
    /// is the first to solve.
    pub fn evaluate(
        &mut self,
        net: &QNetwork,
        cfg: &TrainConfig,
        env_step: u64,
        updates: u64,
    ) -> std::io::Result<bool> {
        let t0 = Instant::now();
        let r = evaluate(net, cfg.eval_episodes, cfg.seed, 0);
        self.eval_seconds += t0.elapsed().as_secs_f64();
        self.eval(env_step, updates, &r)
    }

    fn eval(&mut self, env_step: u64, updates: u64, r: &EvalResult) -> std::io::Result<bool> {
        let wall = self.elapsed();
        self.evals_csv.row(&[
            &env_step,
            &updates,
            &r.mean,
            &r.min,
            &r.max,
            &format_args!("{wall:.4}"),
        ])?;
        self.evals += 1;
        let first = r.mean >= SOLVED_RETURN && self.solved_at.is_none();
        if first {
            self.solved_at = Some(Solved {
                env_steps: env_step,
                episodes: self.episodes,
                seconds: wall,
            });
        }
        Ok(first)
    }

    /// Flushes the CSVs and clears the bar.
    pub fn finish(&mut self) -> std::io::Result<()> {
        self.bar.finish_and_clear();
        self.episodes_csv.flush()?;
        self.evals_csv.flush()
    }
}

/// Prints the human summary of a run.
pub fn print_summary(label: &str, m: &RunMetrics, dir: &RunDir) {
    println!("{label}");
    println!("  stopped by             {:?}", m.stop_reason);
    println!(
        "  solved                 {}",
        if m.solved { "yes" } else { "no" }
    );
    if let (Some(steps), Some(secs)) = (m.env_steps_to_solve, m.seconds_to_solve) {
        println!("  to solve               {steps} env steps, {secs:.2} s");
    }
    println!(
        "  env steps              {} ({:.0}/s)",
        m.env_steps, m.env_steps_per_second
    );
    println!(
        "  updates                {} ({:.0}/s)",
        m.updates, m.updates_per_second
    );
    println!("  episodes               {}", m.episodes);
    println!("  wall seconds           {:.2}", m.wall_seconds);
    println!(
        "  final eval             {:.1} mean return over {} greedy episodes",
        m.final_eval_mean_return, m.final_eval_episodes
    );
    println!(
        "  latency (us)           {:>8} {:>8} {:>8} {:>8} {:>8}",
        "p50", "p90", "p99", "p99.9", "max"
    );
    for (name, p) in [
        ("train_step", &m.train_step),
        ("replay_sample", &m.replay_sample),
        ("replay_update", &m.replay_update),
    ] {
        if p.count > 0 {
            println!(
                "    {name:<20} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
                p.p50, p.p90, p.p99, p.p999, p.max
            );
        }
    }
    println!("  run directory          {}", dir.path().display());
}

/// Prints the transport table of an ipc run.
pub fn print_pipeline(p: &crate::engine::ipc::PipelineMetrics) {
    println!(
        "  transitions            {} sent, {} received, {} dropped, {} rejected as invalid",
        p.transitions_sent, p.transitions_received, p.transitions_dropped, p.transitions_rejected
    );
    if p.actor_restarts > 0 || p.batches_bad_layout > 0 {
        println!(
            "  actor restarts         {} (batches of another layout refused: {})",
            p.actor_restarts, p.batches_bad_layout
        );
    }
    println!(
        "  {:<8} {:>10} {:>10} {:>9} {:>12} {:>14}",
        "actor", "sent", "received", "dropped", "env steps", "env steps/s"
    );
    for a in &p.actors {
        println!(
            "  {:<8} {:>10} {:>10} {:>9} {:>12} {:>14.0}",
            a.index,
            a.batches_sent,
            a.batches_received,
            a.batches_dropped,
            a.env_steps,
            a.env_steps_per_second
        );
    }
    println!(
        "  {:<22} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "", "p50", "p90", "p99", "p99.9", "max"
    );
    for (name, q) in [
        ("batch_transit_us", &p.batch_transit_us),
        ("weight_staleness_us", &p.weight_staleness_us),
        ("policy_lag (versions)", &p.policy_lag),
    ] {
        println!(
            "  {name:<22} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            q.p50, q.p90, q.p99, q.p999, q.max
        );
    }
}
