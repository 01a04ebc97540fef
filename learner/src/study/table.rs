//! The sweep's summary table, one row per (schedule, replay) plus the tabular baseline,
//! written as CSV (for tools) and Markdown (for the README).

use super::StudyError;
use super::aggregate::{mean_std, median};
use super::grid::SweepSpec;
use super::load::{self, RunResult};
use crate::rundir::write_file;
use std::fmt::Write as _;
use std::path::Path;

/// One row of the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Schedule spec.
    pub schedule: String,
    /// Replay name, or `tabular`.
    pub replay: String,
    /// Finished runs.
    pub runs: usize,
    /// Runs that solved.
    pub solved: usize,
    /// Median episodes to solve, over the runs that solved.
    pub median_episodes_to_solve: Option<f64>,
    /// Median env steps to solve, over the runs that solved (DQN only).
    pub median_env_steps_to_solve: Option<f64>,
    /// Mean and standard deviation of the final return over runs.
    pub final_return: Option<(f64, f64)>,
    /// Mean wall seconds per run.
    pub wall_seconds: Option<f64>,
}

fn row(schedule: String, replay: String, runs: &[RunResult]) -> Row {
    let solved: Vec<&RunResult> = runs.iter().filter(|r| r.solved).collect();
    let opt = |v: Vec<f64>| median(&v);
    Row {
        schedule,
        replay,
        runs: runs.len(),
        solved: solved.len(),
        median_episodes_to_solve: opt(solved
            .iter()
            .filter_map(|r| r.episodes_to_solve.map(|e| e as f64))
            .collect()),
        median_env_steps_to_solve: opt(solved
            .iter()
            .filter_map(|r| r.env_steps_to_solve.map(|e| e as f64))
            .collect()),
        final_return: mean_std(
            &runs
                .iter()
                .filter_map(|r| r.final_return)
                .collect::<Vec<_>>(),
        ),
        wall_seconds: mean_std(&runs.iter().map(|r| r.wall_seconds).collect::<Vec<_>>())
            .map(|m| m.0),
    }
}

/// The rows of every cell with at least one finished run.
pub fn rows(root: &Path, spec: &SweepSpec) -> Result<Vec<Row>, StudyError> {
    let mut out = Vec::new();
    for s in &spec.schedules {
        for &r in &spec.replays {
            let runs = load::dqn_cell(root, spec, r, s)?;
            if !runs.is_empty() {
                out.push(row(s.to_string(), r.name().into(), &runs));
            }
        }
    }
    let q = load::qlearn_runs(root, spec)?;
    if !q.is_empty() {
        out.push(row(spec.qlearn_schedule.to_string(), "tabular".into(), &q));
    }
    Ok(out)
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.digits$}"))
}

/// Writes `summary.csv` and `summary.md` into `root`; returns the Markdown.
pub fn write(root: &Path, rows: &[Row]) -> Result<String, StudyError> {
    let mut csv = String::from(
        "schedule,replay,runs,solved,median_episodes_to_solve,median_env_steps_to_solve,final_return_mean,final_return_std,wall_seconds_mean\n",
    );
    let mut md = String::from(
        "| schedule | replay | solved | median episodes to solve | median env steps to solve | final return (mean ± sd) | wall s per run |\n|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let (fm, fs) = r
            .final_return
            .map_or((None, None), |(m, s)| (Some(m), Some(s)));
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{}",
            r.schedule,
            r.replay,
            r.runs,
            r.solved,
            num(r.median_episodes_to_solve, 1),
            num(r.median_env_steps_to_solve, 0),
            num(fm, 2),
            num(fs, 2),
            num(r.wall_seconds, 3)
        );
        let _ = writeln!(
            md,
            "| {} | {} | {}/{} | {} | {} | {} ± {} | {} |",
            r.schedule,
            r.replay,
            r.solved,
            r.runs,
            num(r.median_episodes_to_solve, 0),
            num(r.median_env_steps_to_solve, 0),
            num(fm, 1),
            num(fs, 1),
            num(r.wall_seconds, 2)
        );
    }
    write_file(&root.join("summary.csv"), csv)?;
    write_file(&root.join("summary.md"), &md)?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(solved: Option<u64>, final_return: f64) -> RunResult {
        RunResult {
            returns: vec![1.0],
            solved: solved.is_some(),
            episodes_to_solve: solved,
            env_steps_to_solve: solved.map(|e| e * 100),
            final_return: Some(final_return),
            wall_seconds: 2.0,
        }
    }

    #[test]
    fn medians_are_over_solved_runs_and_returns_over_all() {
        let r = row(
            "exp:0.9999".into(),
            "per".into(),
            &[run(Some(10), 500.0), run(None, 100.0), run(Some(30), 300.0)],
        );
        assert_eq!((r.runs, r.solved), (3, 2));
        assert_eq!(r.median_episodes_to_solve, Some(20.0));
        assert_eq!(r.median_env_steps_to_solve, Some(2000.0));
        let (m, _) = r.final_return.expect("some runs");
        assert!((m - 300.0).abs() < 1e-9);
    }
}
