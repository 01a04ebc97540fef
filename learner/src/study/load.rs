//! Reads finished runs back from their directories: the per-episode returns and the
//! end-of-run metrics a figure or table needs.

use super::grid::{Job, SweepSpec, cell_dir};
use super::{StudyError, is_finished};
use crate::engine::outcome::RunMetrics;
use crate::replay::ReplayKind;
use crate::tabular::QLearnSummary;
use dqn_rollout::Schedule;
use std::path::Path;

/// One finished run, DQN or tabular.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// Return of every training episode, in order.
    pub returns: Vec<f64>,
    /// The run reached the solving criterion.
    pub solved: bool,
    /// Training episodes at the solve.
    pub episodes_to_solve: Option<u64>,
    /// Env steps at the solve (DQN only).
    pub env_steps_to_solve: Option<u64>,
    /// DQN: the final greedy evaluation's mean return; tabular: the last 100 episodes'.
    pub final_return: Option<f64>,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
}

fn load_err(path: &Path, msg: impl std::fmt::Display) -> StudyError {
    StudyError::Load {
        path: path.to_path_buf(),
        msg: msg.to_string(),
    }
}

/// The `return` column of an `episodes.csv`, checked to be finite.
pub fn episode_returns(path: &Path) -> Result<Vec<f64>, StudyError> {
    csv_column(path, "return")
}

/// One column of a run's CSV file (`episodes.csv`, `evals.csv`), checked to be finite.
pub fn csv_column(path: &Path, column: &str) -> Result<Vec<f64>, StudyError> {
    let text = std::fs::read_to_string(path).map_err(|e| load_err(path, e))?;
    let mut lines = text.lines();
    let header = lines.next().ok_or_else(|| load_err(path, "empty file"))?;
    let col = header
        .split(',')
        .position(|h| h == column)
        .ok_or_else(|| load_err(path, format!("no '{column}' column")))?;
    lines
        .enumerate()
        .map(|(i, line)| {
            let field = line
                .split(',')
                .nth(col)
                .ok_or_else(|| load_err(path, format!("line {}: too few fields", i + 2)))?;
            match field.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(load_err(
                    path,
                    format!("line {}: '{field}' is not a finite {column}", i + 2),
                )),
            }
        })
        .collect()
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, StudyError> {
    let text = std::fs::read_to_string(path).map_err(|e| load_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| load_err(path, e))
}

/// Loads the finished run in `dir` (a DQN run unless `tabular`).
pub fn run(dir: &Path, tabular: bool) -> Result<RunResult, StudyError> {
    let returns = episode_returns(&dir.join("episodes.csv"))?;
    let metrics = dir.join("metrics.json");
    Ok(if tabular {
        let m: QLearnSummary = read_json(&metrics)?;
        RunResult {
            returns,
            solved: m.solved,
            episodes_to_solve: m.episodes_to_solve,
            env_steps_to_solve: None,
            final_return: Some(m.final_mean_return_100),
            wall_seconds: m.wall_seconds,
        }
    } else {
        let m: RunMetrics = read_json(&metrics)?;
        RunResult {
            returns,
            solved: m.solved,
            episodes_to_solve: m.episodes_to_solve,
            env_steps_to_solve: m.env_steps_to_solve,
            final_return: m.final_eval_mean_return,
            wall_seconds: m.wall_seconds,
        }
    })
}

/// The finished runs of one DQN cell, one per seed (unfinished seeds are left out).
pub fn dqn_cell(
    root: &Path,
    spec: &SweepSpec,
    replay: ReplayKind,
    schedule: &Schedule,
) -> Result<Vec<RunResult>, StudyError> {
    let dir = cell_dir(root, replay, schedule);
    (0..spec.seeds)
        .map(|seed| dir.join(format!("seed{seed}")))
        .filter(|d| is_finished(d))
        .map(|d| run(&d, false))
        .collect()
}

/// The finished tabular runs.
pub fn qlearn_runs(root: &Path, spec: &SweepSpec) -> Result<Vec<RunResult>, StudyError> {
    (0..spec.seeds)
        .map(|seed| Job::QLearn { seed }.dir(root))
        .filter(|d| is_finished(d))
        .map(|d| run(&d, true))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_are_read_by_column_name_and_bad_values_are_refused() {
        let dir = std::env::temp_dir().join(format!("dqn-load-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        let good = dir.join("good.csv");
        std::fs::write(&good, "episode,return,length\n0,12,12\n1,30.5,31\n").expect("write");
        assert_eq!(episode_returns(&good).expect("parses"), vec![12.0, 30.5]);
        let bad = dir.join("bad.csv");
        std::fs::write(&bad, "episode,return\n0,NaN\n").expect("write");
        let e = episode_returns(&bad).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("NaN"), "{e}");
        let none = dir.join("none.csv");
        std::fs::write(&none, "episode,length\n0,1\n").expect("write");
        assert!(episode_returns(&none).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
