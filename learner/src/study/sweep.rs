//! Runs a sweep's grid on every core: each run is deterministic and independent, so runs
//! are handed to worker threads one at a time. A run whose `metrics.json` exists is
//! finished (it is written last, atomically) and is skipped on resume.

use super::StudyError;
use super::grid::{Job, SweepSpec};
use crate::engine::record::StopReason;
use crate::engine::sync;
use crate::progress::Progress;
use crate::rundir::RunDir;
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

/// Whether a run directory holds a finished run.
pub fn is_finished(dir: &Path) -> bool {
    dir.join("metrics.json").is_file()
}

/// Stores `spec` as `root/sweep.json`, or checks it against the one stored there, so
/// that a resumed sweep never mixes runs of different settings.
fn claim(root: &Path, spec: &SweepSpec) -> Result<RunDir, StudyError> {
    let dir = RunDir::create(root)?;
    let path = root.join("sweep.json");
    let wanted = serde_json::to_value(spec).map_err(std::io::Error::other)?;
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let stored: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| StudyError::Load {
                    path: path.clone(),
                    msg: e.to_string(),
                })?;
            if stored != wanted {
                return Err(StudyError::Config(format!(
                    "{} holds a sweep with other settings ({}); use another --out, or the same flags to resume",
                    root.display(),
                    path.display()
                )));
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => dir.write_json("sweep.json", spec)?,
        Err(e) => return Err(e.into()),
    }
    Ok(dir)
}

/// Runs one job; an interrupted run is not marked finished (no metrics.json).
fn run_job(spec: &SweepSpec, root: &Path, job: &Job) -> Result<(), crate::Error> {
    let dir = RunDir::create(&job.dir(root))?;
    // A run starts afresh: a checkpoint left by an interrupted attempt is stale.
    match std::fs::remove_file(dir.path().join(crate::checkpoint::FILE_NAME)) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e.into()),
        _ => {}
    }
    match *job {
        Job::Dqn {
            schedule,
            replay,
            seed,
        } => {
            let cfg = spec.train_config(schedule, replay, seed);
            dir.write_json("config.json", &cfg)?;
            let m = sync::run(&cfg, &dir, Progress::Hidden, None)?;
            if m.stop_reason == StopReason::Interrupted {
                return Err(StudyError::Interrupted.into());
            }
            dir.write_json("metrics.json", &m)?;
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
    spec.validate()?;
    if jobs == 0 {
        return Err(StudyError::Config("--jobs must be >= 1".into()));
    }
    claim(root, spec)?;
    crate::signal::install();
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
                    if crate::signal::termination_requested() {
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
                if crate::signal::termination_requested() {
                    continue;
                }
                bar.println(format!("sweep: {label} failed: {e}"));
                failures.push(format!("{label}: {e}"));
            }
        }
    });
    bar.finish_and_clear();
    if crate::signal::termination_requested() {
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
