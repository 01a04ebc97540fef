//! What does PER cost against uniform replay? Identical runs (same seeds, same env steps,
//! hence the same number of updates) with each replay, in each engine and at each
//! capacity, run one after another on an otherwise idle machine, and compared seed by
//! seed.

use super::aggregate::median;
use super::plot::{BarGroup, bar_chart};
use super::{StudyError, is_finished};
use crate::config::{Engine, Field, Preset, TrainConfig};
use crate::engine::{self, RunMetrics, RunOptions};
use crate::progress::Progress;
use crate::replay::ReplayKind;
use crate::rundir::{IoError, RunDir, write_file};
use dqn_env::EnvId;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The target for PER's end-to-end cost against uniform at equal updates.
pub const TARGET_RATIO: f64 = 1.10;

/// What to compare.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CompareSpec {
    /// Environment of every run (comparisons written before there was a choice are
    /// CartPole's).
    #[serde(default)]
    pub env: EnvId,
    /// Hyperparameters every run starts from.
    pub preset: Preset,
    /// Seeds 0..seeds.
    pub seeds: u64,
    /// Replay capacities.
    pub capacities: Vec<usize>,
    /// Engines.
    pub engines: Vec<Engine>,
    /// Env steps per run (the same for both replays, so updates match).
    pub max_env_steps: u64,
    /// Actors of ipc runs.
    pub actors: usize,
}

/// Most seeds a comparison runs.
pub const MAX_SEEDS: u64 = 10_000;

impl CompareSpec {
    /// Checks every value and each run's config (memory included), naming the spec
    /// field at fault.
    pub fn validate(&self) -> Result<(), StudyError> {
        let bad = |field, problem: String| Err(StudyError::Invalid { field, problem });
        if !(1..=MAX_SEEDS).contains(&self.seeds) {
            return bad(
                "seeds",
                format!("{} must be in 1..={MAX_SEEDS}", self.seeds),
            );
        }
        if self.capacities.is_empty() {
            return bad("capacities", "needs at least one value".into());
        }
        if self.actors == 0 && self.engines.contains(&Engine::Ipc) {
            return bad(
                "actors",
                "0 must be >= 1: the comparison's ipc runs spawn their actors".into(),
            );
        }
        if self.engines.is_empty() {
            return bad("engines", "needs at least one value".into());
        }
        for (i, c) in self.capacities.iter().enumerate() {
            if self.capacities[i + 1..].contains(c) {
                return bad("capacities", format!("{c} is given twice"));
            }
        }
        for (i, e) in self.engines.iter().enumerate() {
            if self.engines[i + 1..].contains(e) {
                return bad("engines", format!("{} is given twice", e.name()));
            }
        }
        for &cap in &self.capacities {
            for &engine in &self.engines {
                let cfg = run_config(self, cap, engine, ReplayKind::Per, 0);
                cfg.validate().map_err(|e| {
                    let field = match e.field {
                        Field::BufferSize | Field::BatchSize => "capacities",
                        Field::Actors => "actors",
                        Field::MaxEnvSteps => "max_env_steps",
                        _ => return StudyError::Run(e.into()),
                    };
                    let problem = e.describe(&|f| match f {
                        Field::BufferSize => "capacity".into(),
                        other => other.name().into(),
                    });
                    StudyError::Invalid { field, problem }
                })?;
            }
        }
        Ok(())
    }
}

/// Stores `spec` as `root/spec.json`, or checks it against the one stored there, so that
/// a resumed comparison never mixes runs of different settings; the returned directory
/// is locked while the comparison runs.
pub fn claim(root: &Path, spec: &CompareSpec) -> Result<RunDir, StudyError> {
    super::claim_dir(root, "spec.json", spec)
}

/// One run's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// Capacity.
    pub capacity: usize,
    /// Engine.
    pub engine: Engine,
    /// Replay.
    pub replay: ReplayKind,
    /// Seed.
    pub seed: u64,
    /// Gradient steps.
    pub updates: u64,
    /// Wall seconds, evaluations excluded.
    pub train_seconds: f64,
    /// Seconds spent drawing batches and writing priorities back.
    pub replay_seconds: f64,
    /// Wall seconds to the first solving evaluation, evaluations included.
    pub seconds_to_solve: Option<f64>,
}

impl Measured {
    fn from_metrics(spec: (usize, Engine, ReplayKind, u64), m: &RunMetrics) -> Self {
        Self {
            capacity: spec.0,
            engine: spec.1,
            replay: spec.2,
            seed: spec.3,
            updates: m.updates,
            train_seconds: (m.wall_seconds - m.eval_seconds).max(0.0),
            replay_seconds: (m.replay_sample.sum + m.replay_update.sum) * 1e-6,
            seconds_to_solve: m.seconds_to_solve,
        }
    }

    /// Wall seconds per 1000 gradient steps, evaluations excluded.
    pub fn seconds_per_1k_updates(&self) -> f64 {
        self.train_seconds / (self.updates.max(1) as f64 / 1000.0)
    }

    /// Share of the training wall time spent in replay sampling and priority updates.
    pub fn replay_share(&self) -> f64 {
        self.replay_seconds / self.train_seconds.max(1e-12)
    }
}

/// PER against uniform for one (capacity, engine): medians and per-seed ratios.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Capacity.
    pub capacity: usize,
    /// Engine.
    pub engine: Engine,
    /// Median seconds per 1k updates, (uniform, per).
    pub per_1k: (f64, f64),
    /// PER/uniform ratio of seconds per 1k updates: (median, min, max) over seeds.
    pub per_1k_ratio: (f64, f64, f64),
    /// Median replay share, (uniform, per).
    pub replay_share: (f64, f64),
    /// Seeds that solved, (uniform, per).
    pub solved: (usize, usize),
    /// Median seconds to solve over solving seeds, (uniform, per).
    pub to_solve: (Option<f64>, Option<f64>),
    /// PER/uniform ratio of time to solve over seeds where both solved: (median, min, max).
    pub to_solve_ratio: Option<(f64, f64, f64)>,
    /// Seeds compared.
    pub seeds: usize,
}

fn spread(v: &[f64]) -> Option<(f64, f64, f64)> {
    let m = median(v)?;
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((m, lo, hi))
}

/// Pairs the runs of one (capacity, engine) by seed and compares them.
pub fn compare(capacity: usize, engine: Engine, runs: &[Measured]) -> Option<Comparison> {
    let of = |r: ReplayKind| -> Vec<&Measured> {
        runs.iter()
            .filter(|m| m.capacity == capacity && m.engine == engine && m.replay == r)
            .collect()
    };
    let (uni, per) = (of(ReplayKind::Uniform), of(ReplayKind::Per));
    let pairs: Vec<(&Measured, &Measured)> = uni
        .iter()
        .filter_map(|u| per.iter().find(|p| p.seed == u.seed).map(|p| (*u, *p)))
        .collect();
    if pairs.is_empty() {
        return None;
    }
    let med = |v: Vec<f64>| median(&v).unwrap_or(f64::NAN);
    let ratios: Vec<f64> = pairs
        .iter()
        .map(|(u, p)| p.seconds_per_1k_updates() / u.seconds_per_1k_updates().max(1e-12))
        .collect();
    let solve_ratios: Vec<f64> = pairs
        .iter()
        .filter_map(|(u, p)| Some(p.seconds_to_solve? / u.seconds_to_solve?.max(1e-12)))
        .collect();
    let side = |f: &dyn Fn(&Measured) -> f64| {
        (
            med(pairs.iter().map(|(u, _)| f(u)).collect()),
            med(pairs.iter().map(|(_, p)| f(p)).collect()),
        )
    };
    let solve_times = |per_side: bool| {
        let v: Vec<f64> = pairs
            .iter()
            .filter_map(|(u, p)| if per_side { p } else { u }.seconds_to_solve)
            .collect();
        (v.len(), median(&v))
    };
    let (us, ut) = solve_times(false);
    let (ps, pt) = solve_times(true);
    Some(Comparison {
        capacity,
        engine,
        per_1k: side(&Measured::seconds_per_1k_updates),
        per_1k_ratio: spread(&ratios)?,
        replay_share: side(&Measured::replay_share),
        solved: (us, ps),
        to_solve: (ut, pt),
        to_solve_ratio: spread(&solve_ratios),
        seeds: pairs.len(),
    })
}

/// The config of one run.
pub fn run_config(
    spec: &CompareSpec,
    capacity: usize,
    engine: Engine,
    replay: ReplayKind,
    seed: u64,
) -> TrainConfig {
    let mut c = spec.preset.config(spec.env);
    c.hyper.engine = engine;
    c.hyper.replay = replay;
    c.hyper.buffer_size = capacity;
    c.hyper.seed = seed;
    c.budget.max_env_steps = spec.max_env_steps;
    c.budget.until_solved = false;
    c.ipc.actors = spec.actors;
    c.ipc.run_id = Some(format!(
        "cmp{}-{}-{}-{seed}-{capacity}",
        std::process::id(),
        engine.name(),
        replay.name()
    ));
    c
}

/// The run directory of one run under `root`.
pub fn run_dir(
    root: &Path,
    capacity: usize,
    engine: Engine,
    replay: ReplayKind,
    seed: u64,
) -> PathBuf {
    root.join(format!(
        "{}/cap{capacity}/{}/seed{seed}",
        engine.name(),
        replay.name()
    ))
}

/// Runs the whole comparison under `root`, one run at a time; a run finished by an
/// earlier call is read back instead of run again. `on_run` hears of each run and whether
/// it was run now.
pub fn run(
    spec: &CompareSpec,
    root: &Path,
    mut on_run: impl FnMut(&Measured, bool),
) -> Result<Vec<Measured>, StudyError> {
    let mut out = Vec::new();
    for &capacity in &spec.capacities {
        for &engine in &spec.engines {
            for seed in 0..spec.seeds {
                for replay in [ReplayKind::Uniform, ReplayKind::Per] {
                    let path = run_dir(root, capacity, engine, replay, seed);
                    let key = (capacity, engine, replay, seed);
                    if is_finished(&path) {
                        let m = read_metrics(&path)?;
                        let measured = Measured::from_metrics(key, &m);
                        on_run(&measured, false);
                        out.push(measured);
                        continue;
                    }
                    let cfg = run_config(spec, capacity, engine, replay, seed);
                    let dir = RunDir::create(&path)?;
                    let outcome = engine::run(&cfg, &dir, RunOptions::new(Progress::Hidden), None)?;
                    if outcome.interrupted() {
                        return Err(StudyError::Interrupted);
                    }
                    let measured = Measured::from_metrics(key, &outcome.metrics);
                    on_run(&measured, true);
                    out.push(measured);
                }
            }
        }
    }
    Ok(out)
}

/// The metrics of the finished run in `dir`.
fn read_metrics(dir: &Path) -> Result<RunMetrics, StudyError> {
    let path = dir.join("metrics.json");
    let text = std::fs::read_to_string(&path).map_err(|e| IoError::new("reading", &path, e))?;
    serde_json::from_str(&text).map_err(|e| StudyError::Load {
        path,
        msg: e.to_string(),
    })
}

fn secs(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.2}"))
}

/// The Markdown table of `comparisons`.
pub fn markdown(comparisons: &[Comparison]) -> String {
    let mut md = String::from(
        "| capacity | engine | s per 1k updates (uniform / PER) | PER/uniform (median, min-max) | replay share (uniform / PER) | solved (uniform / PER) | s to solve (uniform / PER) | PER/uniform to solve |\n|---|---|---|---|---|---|---|---|\n",
    );
    for c in comparisons {
        let solve = c.to_solve_ratio.map_or_else(
            || "-".into(),
            |(m, lo, hi)| format!("{m:.2}x ({lo:.2}-{hi:.2})"),
        );
        let _ = writeln!(
            md,
            "| {} | {} | {:.3} / {:.3} | {:.2}x ({:.2}-{:.2}) | {:.1}% / {:.1}% | {}/{n} / {}/{n} | {} / {} | {solve} |",
            c.capacity,
            c.engine.name(),
            c.per_1k.0,
            c.per_1k.1,
            c.per_1k_ratio.0,
            c.per_1k_ratio.1,
            c.per_1k_ratio.2,
            100.0 * c.replay_share.0,
            100.0 * c.replay_share.1,
            c.solved.0,
            c.solved.1,
            secs(c.to_solve.0),
            secs(c.to_solve.1),
            n = c.seeds,
        );
    }
    md
}

/// One row of compare.json: compare.md's columns under names a script can read.
#[derive(Debug, serde::Serialize)]
struct JsonRow {
    engine: &'static str,
    capacity: usize,
    seeds: usize,
    uniform_seconds_per_1k_updates: f64,
    per_seconds_per_1k_updates: f64,
    per_uniform_ratio_median: f64,
    per_uniform_ratio_min: f64,
    per_uniform_ratio_max: f64,
    uniform_replay_share: f64,
    per_replay_share: f64,
    uniform_solved: usize,
    per_solved: usize,
    uniform_seconds_to_solve: Option<f64>,
    per_seconds_to_solve: Option<f64>,
    per_uniform_to_solve_median: Option<f64>,
    per_uniform_to_solve_min: Option<f64>,
    per_uniform_to_solve_max: Option<f64>,
}

/// compare.json: a list with one object per (engine, capacity), the table's figures.
pub fn json(comparisons: &[Comparison]) -> String {
    let rows: Vec<JsonRow> = comparisons
        .iter()
        .map(|c| JsonRow {
            engine: c.engine.name(),
            capacity: c.capacity,
            seeds: c.seeds,
            uniform_seconds_per_1k_updates: c.per_1k.0,
            per_seconds_per_1k_updates: c.per_1k.1,
            per_uniform_ratio_median: c.per_1k_ratio.0,
            per_uniform_ratio_min: c.per_1k_ratio.1,
            per_uniform_ratio_max: c.per_1k_ratio.2,
            uniform_replay_share: c.replay_share.0,
            per_replay_share: c.replay_share.1,
            uniform_solved: c.solved.0,
            per_solved: c.solved.1,
            uniform_seconds_to_solve: c.to_solve.0,
            per_seconds_to_solve: c.to_solve.1,
            per_uniform_to_solve_median: c.to_solve_ratio.map(|r| r.0),
            per_uniform_to_solve_min: c.to_solve_ratio.map(|r| r.1),
            per_uniform_to_solve_max: c.to_solve_ratio.map(|r| r.2),
        })
        .collect();
    // Plain numbers and strings: serialising them cannot fail (a NaN becomes null).
    serde_json::to_string_pretty(&rows).unwrap_or_else(|_| "[]".into()) + "\n"
}

/// Writes compare_runs.csv (every run), compare.md, compare.json and compare.png into
/// `root`.
pub fn write(
    root: &Path,
    runs: &[Measured],
    comparisons: &[Comparison],
) -> Result<PathBuf, StudyError> {
    let mut csv = String::from(
        "capacity,engine,replay,seed,updates,train_seconds,replay_seconds,seconds_per_1k_updates,replay_share,seconds_to_solve\n",
    );
    for m in runs {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{}",
            m.capacity,
            m.engine.name(),
            m.replay.name(),
            m.seed,
            m.updates,
            m.train_seconds,
            m.replay_seconds,
            m.seconds_per_1k_updates(),
            m.replay_share(),
            m.seconds_to_solve
                .map_or_else(String::new, |s| format!("{s:.4}"))
        );
    }
    write_file(&root.join("compare_runs.csv"), csv)?;
    write_file(&root.join("compare.md"), markdown(comparisons))?;
    write_file(&root.join("compare.json"), json(comparisons))?;
    let groups: Vec<BarGroup> = comparisons
        .iter()
        .map(|c| BarGroup {
            label: format!("{} {}", c.engine.name(), c.capacity),
            bars: vec![c.per_1k_ratio, c.to_solve_ratio.unwrap_or((0.0, 0.0, 0.0))],
        })
        .collect();
    let png = root.join("compare.png");
    bar_chart(
        &png,
        "PER / uniform wall-clock (median over seeds, whiskers min-max)",
        "PER / uniform",
        &["per 1k updates", "to solve"],
        &groups,
        Some(("target", TARGET_RATIO)),
    )?;
    Ok(png)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(replay: ReplayKind, seed: u64, train: f64, solve: Option<f64>) -> Measured {
        Measured {
            capacity: 100,
            engine: Engine::Sync,
            replay,
            seed,
            updates: 2000,
            train_seconds: train,
            replay_seconds: train / 10.0,
            seconds_to_solve: solve,
        }
    }

    #[test]
    fn runs_are_paired_by_seed() {
        let runs = [
            m(ReplayKind::Uniform, 0, 1.0, Some(1.0)),
            m(ReplayKind::Per, 0, 1.5, Some(3.0)),
            m(ReplayKind::Uniform, 1, 2.0, None),
            m(ReplayKind::Per, 1, 2.2, Some(1.0)),
            m(ReplayKind::Per, 2, 9.0, Some(1.0)),
        ];
        let c = compare(100, Engine::Sync, &runs).expect("pairs");
        assert_eq!(c.seeds, 2);
        assert!((c.per_1k_ratio.1 - 1.1).abs() < 1e-9, "{c:?}");
        assert!((c.per_1k_ratio.2 - 1.5).abs() < 1e-9, "{c:?}");
        assert!((c.per_1k.0 - 0.75).abs() < 1e-9, "{c:?}");
        assert_eq!(c.solved, (1, 2));
        assert_eq!(c.to_solve_ratio, Some((3.0, 3.0, 3.0)));
        assert!((c.replay_share.0 - 0.1).abs() < 1e-9);
        assert!(compare(100, Engine::Ipc, &runs).is_none());
        let json: serde_json::Value = serde_json::from_str(&json(&[c])).expect("json");
        assert_eq!(json[0]["engine"], "sync");
        assert_eq!(json[0]["capacity"], 100);
        assert_eq!(json[0]["per_uniform_ratio_max"], 1.5);
        assert_eq!(json[0]["per_uniform_to_solve_median"], 3.0);
    }
}
