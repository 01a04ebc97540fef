//! Learning quality and speed of the sync engine: the default preset over seeds 0..=9
//! with no replay, uniform and prioritized replay (until solved, 50k env-step budget),
//! then the zoo preset's full 50k steps. Runs one at a time so wall times are honest.
//!
//! `cargo bench -p dqn-benches --bench learning_quality [-- --seeds N]`

use learner::config::{Engine, Preset, TrainConfig};
use learner::engine::{self, RunMetrics, RunOptions};
use learner::progress::Progress;
use learner::replay::ReplayKind;
use learner::rundir::RunDir;
use learner::study::aggregate::median;
use std::path::PathBuf;

/// Where the runs go while they last (removed at the end).
fn scratch() -> PathBuf {
    std::env::temp_dir().join(format!("dqn-learning-quality-{}", std::process::id()))
}

fn run(cfg: &TrainConfig, name: &str) -> RunMetrics {
    let dir = scratch().join(name);
    let rd = RunDir::create(&dir).expect("run directory");
    let m = engine::run(cfg, &rd, RunOptions::new(Progress::Hidden), None)
        .expect("run")
        .metrics;
    let _ = std::fs::remove_dir_all(&dir);
    m
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = args
        .iter()
        .position(|a| a == "--seeds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    println!(
        "sync engine, default preset, seeds 0..={}, until solved (mean of 20 greedy episodes >= 475), budget 50k env steps",
        seeds.saturating_sub(1)
    );
    println!(
        "{:<8} {:>8} {:>18} {:>18} {:>12}",
        "replay", "solved", "median env steps", "median seconds", "updates/s"
    );
    for replay in [ReplayKind::None, ReplayKind::Uniform, ReplayKind::Per] {
        let mut steps = Vec::new();
        let mut secs = Vec::new();
        let mut ups = Vec::new();
        for seed in 0..seeds {
            let mut cfg = Preset::Default.config(dqn_env::EnvId::CartPole);
            cfg.hyper.engine = Engine::Sync;
            cfg.hyper.replay = replay;
            cfg.hyper.seed = seed;
            cfg.budget.until_solved = true;
            let m = run(&cfg, &format!("{replay:?}-{seed}"));
            if let (Some(s), Some(t)) = (m.env_steps_to_solve, m.seconds_to_solve) {
                steps.push(s as f64);
                secs.push(t);
            }
            ups.push(m.updates_per_second);
        }
        let fmt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
        println!(
            "{:<8} {:>5}/{seeds:<2} {:>18} {:>18} {:>12.0}",
            format!("{replay:?}").to_lowercase(),
            steps.len(),
            fmt(median(&steps), 0),
            fmt(median(&secs), 2),
            median(&ups).unwrap_or(0.0)
        );
    }
    let mut zoo = Preset::Zoo.config(dqn_env::EnvId::CartPole);
    zoo.hyper.engine = Engine::Sync;
    println!();
    for threads in [1, 2] {
        zoo.budget.learner_threads = threads;
        let m = run(&zoo, &format!("zoo-{threads}"));
        let on = if threads == 1 {
            String::new()
        } else {
            format!(", {threads} learner threads")
        };
        println!(
            "zoo preset, seed 0{on}: {} env steps, {} updates in {:.1} s ({:.0} updates/s), final eval {}, solved: {}",
            m.env_steps,
            m.updates,
            m.wall_seconds,
            m.updates_per_second,
            m.final_eval_mean_return
                .map_or_else(|| "none".into(), |r| format!("{r:.1}")),
            m.solved
        );
    }
    let _ = std::fs::remove_dir_all(scratch());
}
