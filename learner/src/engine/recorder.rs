//! What a DQN run writes as it goes: episodes.csv, evals.csv, TensorBoard's events and
//! its progress (a bar, or plain lines where stderr is not a terminal).

use super::eval::EvalResult;
use crate::progress::Progress;
use crate::rundir::{CsvWriter, DamagedFile, IoError, RunDir, Seconds, Short};
use crate::tensorboard::EventWriter;
use indicatif::ProgressBar;
use std::collections::VecDeque;

/// Training episodes whose returns are kept for the live mean (the progress bar shows
/// the latest 10) and for a run that cannot be evaluated greedily.
pub const RECENT_EPISODES: usize = 100;
use std::time::Instant;

/// Writes rows and the progress bar while a run goes.
#[derive(Debug)]
pub struct Recorder {
    episodes_csv: CsvWriter,
    evals_csv: CsvWriter,
    bar: ProgressBar,
    /// Plain progress lines: how often, and when the last was printed.
    lines: Option<(std::time::Duration, Instant)>,
    /// The env-step budget the progress is shown against.
    max_env_steps: u64,
    /// Mean evaluation return that counts as solved (the env's reward threshold).
    threshold: f64,
    /// TensorBoard's event file (None: turned off).
    tb: Option<EventWriter>,
    /// When, at which env step and after how many updates the rates were last logged
    /// (None: not yet in this process).
    rates_at: Option<(Instant, u64, u64)>,
    start: Instant,
    /// Since when the run's clock stands still (a run waiting for its actors).
    held: Option<Instant>,
    recent: VecDeque<f64>,
    episodes: u64,
    evals: u64,
    solved_at: Option<Solved>,
    eval_seconds: f64,
    standing: Standing,
}

/// The best periodic evaluation so far: the policy `best.safetensors` holds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BestEval {
    /// Env steps when it was evaluated.
    pub env_step: u64,
    /// Gradient steps when it was evaluated.
    pub updates: u64,
    /// Its mean return.
    pub mean_return: f64,
}

/// How the periodic evaluations stand: the best, and whether the policy stayed solved.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Standing {
    /// The best evaluation.
    pub best: Option<BestEval>,
    /// Evaluations after the first solving one.
    pub after_first_solve: u64,
    /// Of those, the ones that reached the threshold.
    pub at_threshold_after_first_solve: u64,
}

impl Standing {
    /// The fraction of evaluations after the first solve that reached the threshold
    /// (None: there were none).
    pub fn stayed_solved(&self) -> Option<f64> {
        (self.after_first_solve > 0)
            .then(|| self.at_threshold_after_first_solve as f64 / self.after_first_solve as f64)
    }
}

/// What one evaluation changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvalNews {
    /// It is the first to reach the threshold.
    pub first_solve: bool,
    /// It is the best so far.
    pub new_best: bool,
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
    /// The best evaluation and the evaluations after the first solve (absent in
    /// checkpoints of earlier builds: counted afresh).
    #[serde(default)]
    pub standing: Standing,
}

const EPISODES_HEADER: [&str; 6] = [
    "episode",
    "env_step",
    "return",
    "length",
    "epsilon",
    "wall_seconds",
];
const EVALS_HEADER: [&str; 9] = [
    "env_step",
    "updates",
    "mean_return",
    "min_return",
    "max_return",
    "wall_seconds",
    "q_mean",
    "q_max",
    "weight_norm",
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

/// Why a run's records could not be continued.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    /// A file could not be written.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A CSV is missing or not what the checkpoint counted.
    #[error(transparent)]
    Damaged(#[from] DamagedFile),
}

impl Recorder {
    /// Opens the CSVs in `dir` (and a TensorBoard event file if `tensorboard`) and, if
    /// shown, a bar over `max_env_steps`; an evaluation with a mean return of at least
    /// `threshold` counts as solved.
    pub fn new(
        dir: &RunDir,
        max_env_steps: u64,
        threshold: f64,
        progress: Progress,
        tensorboard: bool,
    ) -> Result<Self, IoError> {
        Ok(Self {
            episodes_csv: dir.csv("episodes.csv", &EPISODES_HEADER)?,
            evals_csv: dir.csv("evals.csv", &EVALS_HEADER)?,
            bar: progress.bar(max_env_steps, "env steps"),
            lines: progress.line_every().map(|every| (every, Instant::now())),
            max_env_steps,
            threshold,
            tb: tensorboard
                .then(|| EventWriter::create(dir.path()))
                .transpose()?,
            rates_at: None,
            start: Instant::now(),
            held: None,
            recent: VecDeque::with_capacity(RECENT_EPISODES),
            episodes: 0,
            evals: 0,
            solved_at: None,
            eval_seconds: 0.0,
            standing: Standing::default(),
        })
    }

    /// Continues a checkpointed run in `dir` at env step `env_step`: rows written after
    /// the checkpoint are cut from the CSVs, which are then appended to, and the new
    /// TensorBoard file starts with a restart mark that drops the old files' later steps.
    pub fn resume(
        dir: &RunDir,
        max_env_steps: u64,
        threshold: f64,
        progress: Progress,
        tensorboard: bool,
        s: &RecorderState,
        env_step: u64,
    ) -> Result<Self, ResumeError> {
        // Both files are checked before either is rewritten or an event file made.
        let episodes = dir.csv_kept("episodes.csv", &EPISODES_HEADER, s.episodes)?;
        let evals = dir.csv_kept("evals.csv", &EVALS_HEADER, s.evals)?;
        let mut tb = tensorboard
            .then(|| EventWriter::create(dir.path()))
            .transpose()?;
        if let Some(tb) = &mut tb {
            tb.restart(env_step)?;
        }
        let elapsed = std::time::Duration::from_secs_f64(s.elapsed_seconds.max(0.0));
        Ok(Self {
            episodes_csv: dir.csv_continue(episodes)?,
            evals_csv: dir.csv_continue(evals)?,
            bar: progress.bar(max_env_steps, "env steps"),
            lines: progress.line_every().map(|every| (every, Instant::now())),
            max_env_steps,
            threshold,
            tb,
            rates_at: None,
            start: Instant::now()
                .checked_sub(elapsed)
                .unwrap_or_else(Instant::now),
            held: None,
            recent: s.recent.iter().copied().collect(),
            episodes: s.episodes,
            evals: s.evals,
            solved_at: s.solved_at,
            eval_seconds: s.eval_seconds,
            standing: s.standing,
        })
    }

    /// What has been counted so far; flushes the CSVs so that they hold every counted row.
    pub fn state(&mut self) -> Result<RecorderState, IoError> {
        self.episodes_csv.flush()?;
        self.evals_csv.flush()?;
        self.flush_events()?;
        Ok(RecorderState {
            episodes: self.episodes,
            evals: self.evals,
            recent: self.recent.iter().copied().collect(),
            solved_at: self.solved_at,
            eval_seconds: self.eval_seconds,
            elapsed_seconds: self.elapsed(),
            standing: self.standing,
        })
    }

    /// Seconds the run's clock has run since it started.
    pub fn elapsed(&self) -> f64 {
        self.held
            .unwrap_or_else(Instant::now)
            .saturating_duration_since(self.start)
            .as_secs_f64()
    }

    /// Stops the run's clock until [`Self::release_clock`].
    pub fn hold_clock(&mut self) {
        self.held.get_or_insert_with(Instant::now);
    }

    /// Starts the run's clock again where it stood.
    pub fn release_clock(&mut self) {
        if let Some(held) = self.held.take() {
            self.start += held.elapsed();
        }
    }

    /// Episodes recorded.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Where the run stood at its first solving evaluation.
    pub fn solved_at(&self) -> Option<Solved> {
        self.solved_at
    }

    /// The mean return of the latest training episodes (up to [`RECENT_EPISODES`]) and
    /// how many there are.
    pub fn recent_mean(&self) -> (f64, usize) {
        let n = self.recent.len();
        (self.recent.iter().sum::<f64>() / n.max(1) as f64, n)
    }

    /// Records one finished training episode.
    pub fn episode(
        &mut self,
        env_step: u64,
        ret: f64,
        length: u32,
        epsilon: f64,
    ) -> Result<(), IoError> {
        let wall = self.elapsed();
        self.episodes_csv.row(&[
            &self.episodes,
            &env_step,
            &ret,
            &length,
            &Short(epsilon),
            &Seconds(wall),
        ])?;
        self.episodes += 1;
        if self.recent.len() == RECENT_EPISODES {
            self.recent.pop_front();
        }
        self.recent.push_back(ret);
        self.scalars(
            env_step,
            &[
                ("charts/episodic_return", ret),
                ("charts/episodic_length", f64::from(length)),
                ("charts/epsilon", epsilon),
            ],
        )
    }

    /// Writes `scalars` at `env_step` to the TensorBoard log, if there is one.
    pub fn scalars(&mut self, env_step: u64, scalars: &[(&str, f64)]) -> Result<(), IoError> {
        match &mut self.tb {
            Some(tb) => tb.scalars(env_step, scalars),
            None => Ok(()),
        }
    }

    fn flush_events(&mut self) -> Result<(), IoError> {
        self.tb.as_mut().map_or(Ok(()), EventWriter::flush)
    }

    /// Updates the bar to `env_step` with live figures; about once a second, logs the
    /// env steps and updates per second since the last time.
    pub fn tick(&mut self, env_step: u64, epsilon: f64, updates: u64) -> Result<(), IoError> {
        let now = (Instant::now(), env_step, updates);
        let (at, steps0, updates0) = *self.rates_at.get_or_insert(now);
        let dt = at.elapsed().as_secs_f64();
        if dt >= 1.0 {
            self.rates_at = Some(now);
            self.scalars(
                env_step,
                &[
                    ("charts/SPS", env_step.saturating_sub(steps0) as f64 / dt),
                    (
                        "charts/updates_per_s",
                        updates.saturating_sub(updates0) as f64 / dt,
                    ),
                ],
            )?;
        }
        self.bar.set_position(env_step);
        let last10 = self.recent.iter().rev().take(10);
        let recent = last10.sum::<f64>() / self.recent.len().clamp(1, 10) as f64;
        let ups = updates as f64 / self.elapsed().max(1e-9);
        self.bar.set_message(format!(
            "ep {} ret10 {recent:.0} eps {epsilon:.3} upd/s {ups:.0}",
            self.episodes
        ));
        if let Some((every, last)) = &mut self.lines
            && last.elapsed() >= *every
        {
            *last = Instant::now();
            let share = 100.0 * env_step as f64 / self.max_env_steps.max(1) as f64;
            let recent = if self.recent.is_empty() {
                "none yet".to_string()
            } else {
                format!("{recent:.1}")
            };
            tracing::info!(
                "{:.0} s, env steps {env_step}/{} ({share:.0}%), episodes {}, mean return of the latest 10 {recent}, epsilon {epsilon:.3}, updates {updates} ({ups:.0}/s)",
                self.elapsed(),
                self.max_env_steps,
                self.episodes,
            );
        }
        Ok(())
    }

    /// Seconds spent in periodic evaluations so far.
    pub fn eval_seconds(&self) -> f64 {
        self.eval_seconds
    }

    /// Records one periodic evaluation that took `seconds`, of a network whose
    /// parameters have the L2 norm `weight_norm`.
    pub fn eval(
        &mut self,
        env_step: u64,
        updates: u64,
        r: &EvalResult,
        weight_norm: f64,
        seconds: f64,
    ) -> Result<EvalNews, IoError> {
        self.eval_seconds += seconds;
        let wall = self.elapsed();
        self.evals_csv.row(&[
            &env_step,
            &updates,
            &r.mean,
            &r.min,
            &r.max,
            &Seconds(wall),
            &Short(r.q_mean),
            &Short(r.q_max),
            &Short(weight_norm),
        ])?;
        self.evals += 1;
        self.scalars(
            env_step,
            &[
                ("eval/episodic_return", r.mean),
                ("eval/min_return", r.min),
                ("eval/max_return", r.max),
                ("eval/q_mean", r.q_mean),
                ("eval/q_max", r.q_max),
                ("eval/weight_norm", weight_norm),
            ],
        )?;
        self.flush_events()?;
        let solved = r.mean >= self.threshold;
        let first_solve = solved && self.solved_at.is_none();
        if first_solve {
            self.solved_at = Some(Solved {
                env_steps: env_step,
                episodes: self.episodes,
                seconds: wall,
            });
        } else if self.solved_at.is_some() {
            self.standing.after_first_solve += 1;
            self.standing.at_threshold_after_first_solve += u64::from(solved);
        }
        let new_best = self.standing.best.is_none_or(|b| r.mean > b.mean_return);
        if new_best {
            self.standing.best = Some(BestEval {
                env_step,
                updates,
                mean_return: r.mean,
            });
        }
        Ok(EvalNews {
            first_solve,
            new_best,
        })
    }

    /// How the periodic evaluations stand.
    pub fn standing(&self) -> Standing {
        self.standing
    }

    /// Flushes the CSVs and the event file, and clears the bar.
    pub fn finish(&mut self) -> Result<(), IoError> {
        self.bar.finish_and_clear();
        self.episodes_csv.flush()?;
        self.evals_csv.flush()?;
        self.flush_events()
    }
}
