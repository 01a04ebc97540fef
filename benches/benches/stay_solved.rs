//! Does the default preset stay solved? The sync engine over seeds 100.., for a fixed
//! env-step budget past the first solve, with uniform and prioritized replay, before
//! (the preset as it was until issue 16: 64x64, a 50k plain ring, training every 4 steps,
//! one learning rate throughout) and after (the preset as it is). Prints issue 16's goal
//! figures and, with `--plot DIR`, draws evaluation return against env steps with a band
//! of one standard deviation across seeds.
//!
//! Every figure counts env steps and evaluations, which the sync engine makes identical in
//! every pass, so two runs go at a time (one per core) without changing a number.
//!
//! `cargo bench -p dqn-benches --bench stay_solved [-- --seeds N --steps N --plot DIR]`
//! (cargo runs it in `benches/`: a relative DIR is taken from there).

use learner::config::{Engine, Preset, TrainConfig};
use learner::engine::{self, RunMetrics, RunOptions};
use learner::progress::Progress;
use learner::replay::ReplayKind;
use learner::rundir::RunDir;
use learner::study::aggregate::{Band, median};
use learner::study::load::csv_column;
use learner::study::plot::{Line, Panel, line_panels};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The first seed (issue 16 reported seeds 100-102).
const FIRST_SEED: u64 = 100;
/// The return that counts as solved.
const THRESHOLD: f64 = 475.0;

/// Where the runs go while they last (removed at the end).
fn scratch() -> PathBuf {
    std::env::temp_dir().join(format!("dqn-stay-solved-{}", std::process::id()))
}

/// The default preset as it was before issue 16.
fn before(cfg: &mut TrainConfig) {
    let h = &mut cfg.hyper;
    h.hidden = vec![64, 64];
    h.buffer_size = 50_000;
    h.train_frequency = 4;
    h.terminal_reserve = 0.0;
    h.solved_lr_scale = 1.0;
}

/// What one run left: its metrics and its periodic evaluations' mean returns.
struct Outcome {
    metrics: RunMetrics,
    evals: Vec<f64>,
}

fn run(cfg: &TrainConfig, dir: &Path) -> Outcome {
    let rd = RunDir::create(dir).expect("run directory");
    let metrics = engine::run(cfg, &rd, RunOptions::new(Progress::Hidden), None)
        .expect("run")
        .metrics;
    let evals = csv_column(&dir.join("evals.csv"), "mean_return").expect("evals.csv");
    let _ = std::fs::remove_dir_all(dir);
    Outcome { metrics, evals }
}

/// Runs every config on two threads; outcomes come back in config order.
fn run_all(cfgs: &[(String, TrainConfig)]) -> Vec<Outcome> {
    let next = AtomicUsize::new(0);
    let done: Mutex<Vec<Option<Outcome>>> = Mutex::new((0..cfgs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some((name, cfg)) = cfgs.get(i) else {
                        break;
                    };
                    let o = run(cfg, &scratch().join(name));
                    done.lock().expect("no worker panicked")[i] = Some(o);
                }
            });
        }
    });
    done.into_inner()
        .expect("no worker panicked")
        .into_iter()
        .map(|o| o.expect("every run finished"))
        .collect()
}

/// The value after `name`, if given; a value that does not parse ends the bench (exit 2).
fn arg<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    let i = args.iter().position(|a| a == name)?;
    match args.get(i + 1).map(|v| v.parse()) {
        Some(Ok(v)) => Some(v),
        _ => usage(&format!("{name} needs a value")),
    }
}

fn usage(msg: &str) -> ! {
    eprintln!("stay_solved: {msg}; usage: [--seeds N>=1] [--steps N>=1] [--plot DIR]");
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = arg(&args, "--seeds").unwrap_or(10);
    let steps: u64 = arg(&args, "--steps").unwrap_or(300_000);
    let plot: Option<PathBuf> = arg(&args, "--plot");
    if seeds == 0 || steps == 0 || FIRST_SEED.checked_add(seeds).is_none() {
        usage("--seeds and --steps must be at least 1");
    }
    println!(
        "sync engine, seeds {FIRST_SEED}..={}, {steps} env steps, evaluation (20 greedy episodes) every 1000",
        FIRST_SEED + seeds - 1
    );
    println!(
        "{:<8} {:<7} {:>22} {:>14} {:>16} {:>12} {:>10}",
        "replay",
        "preset",
        "stayed (median, min)",
        "final >= 475",
        "median to solve",
        "within 50k",
        "best"
    );
    let mut panels = Vec::new();
    for replay in [ReplayKind::Uniform, ReplayKind::Per] {
        let mut lines = Vec::new();
        for (label, old) in [("before", true), ("after", false)] {
            let cfgs: Vec<(String, TrainConfig)> = (FIRST_SEED..FIRST_SEED + seeds)
                .map(|seed| {
                    let mut cfg = Preset::Default.config(dqn_env::EnvId::CartPole);
                    if old {
                        before(&mut cfg);
                    }
                    cfg.hyper.engine = Engine::Sync;
                    cfg.hyper.replay = replay;
                    cfg.hyper.seed = seed;
                    cfg.budget.max_env_steps = steps;
                    (format!("{}-{label}-{seed}", replay.name()), cfg)
                })
                .collect();
            let outcomes = run_all(&cfgs);
            let m: Vec<&RunMetrics> = outcomes.iter().map(|o| &o.metrics).collect();
            let stayed: Vec<f64> = m
                .iter()
                .map(|m| m.evals_at_threshold_after_first_solve.unwrap_or(0.0))
                .collect();
            let to_solve: Vec<f64> = m
                .iter()
                .filter_map(|m| m.env_steps_to_solve.map(|s| s as f64))
                .collect();
            let best: Vec<f64> = m.iter().filter_map(|m| m.best_eval_mean_return).collect();
            let count = |f: &dyn Fn(&RunMetrics) -> bool| m.iter().filter(|m| f(m)).count();
            println!(
                "{:<8} {:<7} {:>15.3}, {:.3} {:>11}/{seeds} {:>16} {:>9}/{seeds} {:>10}",
                replay.name(),
                label,
                median(&stayed).unwrap_or(0.0),
                stayed.iter().copied().fold(f64::INFINITY, f64::min),
                count(&|m| m.final_eval_mean_return.is_some_and(|r| r >= THRESHOLD)),
                median(&to_solve).map_or("-".into(), |s| format!("{s:.0}")),
                count(&|m| m.env_steps_to_solve.is_some_and(|s| s <= 50_000)),
                median(&best).map_or("-".into(), |b| format!("{b:.1}")),
            );
            let curves: Vec<Vec<f64>> = outcomes.into_iter().map(|o| o.evals).collect();
            lines.push(Line {
                label: label.into(),
                band: Band::across(&curves),
            });
        }
        panels.push(Panel {
            title: format!("{} replay", replay.name()),
            x_label: "env steps (thousands)".into(),
            y_label: "evaluation mean return (20 greedy episodes)".into(),
            lines,
        });
    }
    let _ = std::fs::remove_dir_all(scratch());
    if let Some(dir) = plot {
        let path = dir.join("stay_solved.png");
        let title = format!(
            "Default preset before and after issue 16: mean and one std over seeds {FIRST_SEED}..={}",
            FIRST_SEED + seeds - 1
        );
        line_panels(&path, &title, &panels, 2).expect("figure");
        println!("\nwrote {}", path.display());
    }
}
