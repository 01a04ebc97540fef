//! PER against uniform replay on every environment, with one-step and n-step returns: the
//! default preset of CartPole-v1, Acrobot-v1 and MountainCar-v0 over seeds 0..N, sync
//! engine, until solved within the preset's env-step budget, for each `--n-step` of the
//! list. Prints, per env, n and replay, the solve rate, the median (and range) of env
//! steps and seconds to solve, and the learner's cost per update (replay sample + gradient
//! step + priority update, from the per-update timers), with PER's ratio to uniform at the
//! same n. Runs one at a time so that seconds are honest. With `--plot DIR` draws the env
//! steps to solve as `DIR/env_study.png`.
//!
//! `cargo bench -p dqn-benches --bench env_study [-- --seeds N --n-steps 1,3 --plot DIR]`

use dqn_env::EnvId;
use learner::config::{Engine, Preset};
use learner::engine::{self, RunMetrics, RunOptions};
use learner::progress::Progress;
use learner::replay::ReplayKind;
use learner::rundir::RunDir;
use learner::study::aggregate::median;
use learner::study::plot::{BarGroup, bar_chart};
use std::path::PathBuf;

/// Where the runs go while they last (removed at the end).
fn scratch() -> PathBuf {
    std::env::temp_dir().join(format!("dqn-env-study-{}", std::process::id()))
}

fn run(env: EnvId, replay: ReplayKind, n_step: u64, seed: u64) -> RunMetrics {
    let mut cfg = Preset::Default.config(env);
    cfg.hyper.engine = Engine::Sync;
    cfg.hyper.replay = replay;
    cfg.hyper.n_step = n_step;
    cfg.hyper.seed = seed;
    cfg.budget.until_solved = true;
    cfg.validate().expect("a valid --n-steps");
    let dir = scratch().join(format!("{env}-{replay:?}-{n_step}-{seed}"));
    let rd = RunDir::create(&dir).expect("run directory");
    let opts = RunOptions {
        tensorboard: false,
        ..RunOptions::new(Progress::Hidden)
    };
    let m = engine::run(&cfg, &rd, opts, None).expect("run").metrics;
    let _ = std::fs::remove_dir_all(&dir);
    m
}

/// Microseconds of learner work per gradient step.
fn us_per_update(m: &RunMetrics) -> f64 {
    let work = m.train_step.sum + m.replay_sample.sum + m.replay_update.sum;
    work / m.updates.max(1) as f64
}

fn flag<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    let i = args.iter().position(|a| a == name)?;
    args.get(i + 1).map(String::as_str)
}

/// Median, low and high (0s when empty).
fn spread(v: &[f64]) -> (f64, f64, f64) {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    match median(v) {
        Some(m) => (m, lo, hi),
        None => (0.0, 0.0, 0.0),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = flag(&args, "--seeds")
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let plot = flag(&args, "--plot").map(PathBuf::from);
    let n_steps: Vec<u64> = flag(&args, "--n-steps")
        .unwrap_or("1,3")
        .split(',')
        .map(|n| n.parse().expect("--n-steps: a list of whole numbers"))
        .collect();
    println!(
        "sync engine, default preset per env, seeds 0..={}, until solved (mean greedy eval return >= the env's threshold), one run at a time",
        seeds.saturating_sub(1)
    );
    println!(
        "{:<12} {:<8} {:>3} {:>7} {:>24} {:>20} {:>10} {:>9}",
        "env",
        "replay",
        "n",
        "solved",
        "env steps to solve",
        "seconds to solve",
        "us/update",
        "PER/unif"
    );
    let mut groups = Vec::new();
    for env in EnvId::ALL {
        let budget = Preset::Default.config(env).budget.max_env_steps;
        let mut bars = Vec::new();
        for &n_step in &n_steps {
            let mut uniform_cost = None;
            for replay in [ReplayKind::Uniform, ReplayKind::Per] {
                let (mut steps, mut secs, mut cost) = (Vec::new(), Vec::new(), Vec::new());
                for seed in 0..seeds {
                    let m = run(env, replay, n_step, seed);
                    if let (Some(s), Some(t)) = (m.env_steps_to_solve, m.seconds_to_solve) {
                        steps.push(s as f64);
                        secs.push(t);
                    }
                    cost.push(us_per_update(&m));
                }
                let (s, s_lo, s_hi) = spread(&steps);
                let (t, t_lo, t_hi) = spread(&secs);
                let c = median(&cost).unwrap_or(0.0);
                let ratio = match uniform_cost {
                    None => {
                        uniform_cost = Some(c);
                        "-".to_string()
                    }
                    Some(u) => format!("{:.2}x", c / u),
                };
                println!(
                    "{:<12} {:<8} {n_step:>3} {:>4}/{seeds:<2} {:>24} {:>20} {:>10.1} {:>9}",
                    env.spec().gym_id,
                    format!("{replay:?}").to_lowercase(),
                    steps.len(),
                    format!("{s:.0} [{s_lo:.0}-{s_hi:.0}]"),
                    format!("{t:.2} [{t_lo:.2}-{t_hi:.2}]"),
                    c,
                    ratio
                );
                bars.push((s, s_lo, s_hi));
            }
        }
        groups.push(BarGroup {
            label: format!("{} (budget {}k)", env.spec().gym_id, budget / 1000),
            bars,
        });
    }
    let _ = std::fs::remove_dir_all(scratch());
    let series: Vec<String> = n_steps
        .iter()
        .flat_map(|n| [format!("uniform, n={n}"), format!("PER, n={n}")])
        .collect();
    if let Some(dir) = plot {
        std::fs::create_dir_all(&dir).expect("plot directory");
        let path = dir.join("env_study.png");
        bar_chart(
            &path,
            &format!(
                "Env steps to solve, default preset, seeds 0..={} (median, min-max)",
                seeds.saturating_sub(1)
            ),
            "env steps to solve",
            &series.iter().map(String::as_str).collect::<Vec<_>>(),
            &groups,
            None,
        )
        .expect("figure");
        println!("figure {}", path.display());
    }
}
