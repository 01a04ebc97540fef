//! Runs a sweep's grid on every core: each run is deterministic and independent, so runs
//! are handed to worker threads one at a time. A finished run (see [`is_finished`]) is
//! skipped on resume.

use super::grid::{Job, SweepSpec};
use super::{StudyError, is_finished};
use crate::engine::{self, RunOptions};
use crate::progress::Progress;
use crate::rundir::{IoError, RunDir};
use crate::tabular;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

/// What a sweep did.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepReport {
    /// Runs in the grid.
    pub total: usize,
    /// Runs already finished by an earlier sweep, skipped.
    pub skipped: usize,
    /// Runs finished now.
    pub ran: usize,
}

/// Stores `spec` as `root/sweep.json`, or checks it against the one stored there, so
/// that a resumed sweep never mixes runs of different settings.
fn claim(root: &Path, spec: &SweepSpec) -> Result<RunDir, StudyError> {
    super::claim_dir(root, "sweep.json", spec)
}

/// Runs one job; an interrupted run is not finished (its metrics say so).
fn run_job(spec: &SweepSpec, root: &Path, job: &Job) -> Result<(), StudyError> {
    let dir = RunDir::create(&job.dir(root))?;
    // A run starts afresh: a checkpoint left by an interrupted attempt is stale.
    let stale = dir.path().join(crate::engine::checkpoint::FILE_NAME);
    match std::fs::remove_file(&stale) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(IoError::new("removing", &stale, e).into());
        }
        _ => {}
    }
    match *job {
        Job::Dqn {
            schedule,
            replay,
            seed,
        } => {
            let cfg = spec.train_config(schedule, replay, seed);
            let outcome = engine::run(&cfg, &dir, RunOptions::new(Progress::Hidden), None)?;
            if outcome.interrupted() {
                return Err(StudyError::Interrupted);
            }
        }
        Job::QLearn { seed } => {
            let episodes = spec.qlearn_episodes.unwrap_or(1);
            tabular::run_in_dir(&spec.qlearn_config(episodes, seed), &dir, Progress::Hidden)?;
        }
    }
    Ok(())
}

/// Runs every unfinished run of `spec` under `root` on `jobs` threads, with one progress
/// bar over the whole grid.
pub fn run(
    spec: &SweepSpec,
    root: &Path,
    jobs: usize,
    progress: Progress,
) -> Result<SweepReport, StudyError> {
    spec.validate(jobs)?;
    let _root = claim(root, spec)?;
    let all = spec.jobs();
    let todo: Vec<Job> = all
        .iter()
        .filter(|j| !is_finished(&j.dir(root)))
        .cloned()
        .collect();
    let skipped = all.len() - todo.len();
    let bar = progress.bar(all.len() as u64, "runs");
    bar.set_position(skipped as u64);
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel();
    let mut failures = Vec::new();
    std::thread::scope(|s| {
        for _ in 0..jobs.min(todo.len()) {
            let tx = tx.clone();
            let (todo, next) = (&todo, &next);
            s.spawn(move || {
                loop {
                    if dqn_os::signal::termination_requested() {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = todo.get(i) else { break };
                    let result = run_job(spec, root, job).map_err(|e| e.to_string());
                    if tx.send((job.label(), result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (label, result) in rx {
            bar.inc(1);
            bar.set_message(format!("last: {label}"));
            if let Err(e) = result {
                if dqn_os::signal::termination_requested() {
                    continue;
                }
                tracing::warn!("sweep: {label} failed: {e}");
                failures.push(format!("{label}: {e}"));
            }
        }
    });
    bar.finish_and_clear();
    if dqn_os::signal::termination_requested() {
        return Err(StudyError::Interrupted);
    }
    if let Some(first) = failures.first() {
        return Err(StudyError::Runs {
            failed: failures.len(),
            total: todo.len(),
            first: first.clone(),
        });
    }
    Ok(SweepReport {
        total: all.len(),
        skipped,
        ran: todo.len(),
    })
}
