//! The study's PER question asked again with Ape-X's parts, on every environment: the
//! default preset of CartPole-v1, Acrobot-v1 and MountainCar-v0 over seeds 0..N, sync
//! engine, until solved within the preset's env-step budget, for each `--n-step` of the
//! list x a plain and (with `--dueling off,on`) a dueling head x uniform replay, PER
//! starting new transitions at the largest priority and (with `--initial max,actor`) PER
//! starting them at the stepper's scores. Prints, per combination, the solve rate, the
//! median (and range) of env steps and seconds to solve, the final evaluation's return,
//! the learner's cost per update (replay sample + gradient step + priority update, from
//! the per-update timers) with its ratio to uniform's at the same n and head, and PER's
//! own share of it (sample + priority update). Runs one at a time so that seconds are
//! honest. With `--plot DIR` draws the env steps to solve as `DIR/env_study.png` and, per
//! env, the periodic evaluations' mean return across seeds with a one-sigma band as
//! `DIR/env_study_<env>.png` (a run stops once solved: its curve holds its last
//! evaluation after that).
//!
//! `cargo bench -p dqn-benches --bench env_study [-- --seeds N --n-steps 1,3 --dueling
//! off,on --initial max,actor --plot DIR]`

use dqn_env::EnvId;
use learner::config::{Engine, Preset};
use learner::engine::{self, RunMetrics, RunOptions};
use learner::progress::Progress;
use learner::replay::{InitialPriority, ReplayKind};
use learner::rundir::RunDir;
use learner::study::aggregate::{Band, median};
use learner::study::load::csv_column;
use learner::study::plot::{BarGroup, Line, Panel, bar_chart, line_panels};
use std::path::{Path, PathBuf};

/// Where the runs go while they last (removed at the end).
fn scratch() -> PathBuf {
    std::env::temp_dir().join(format!("dqn-env-study-{}", std::process::id()))
}

/// One cell of the study: what a run of an env's default preset changes.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Combo {
    replay: ReplayKind,
    initial: InitialPriority,
    n_step: u64,
    dueling: bool,
}

impl Combo {
    /// The replay column: uniform, per (max) or per-actor.
    fn replay_name(&self) -> &'static str {
        match (self.replay, self.initial) {
            (ReplayKind::Per, InitialPriority::Actor) => "per-actor",
            (ReplayKind::Per, _) => "per",
            _ => "uniform",
        }
    }

    fn label(&self) -> String {
        let head = if self.dueling { ", dueling" } else { "" };
        format!("{}, n={}{head}", self.replay_name(), self.n_step)
    }
}

/// One env's evaluation curves: the env, its evaluation interval, a band per combination.
type EnvCurves = (EnvId, u64, Vec<(Combo, Band)>);

/// What one run left: its metrics and its evaluation curve on the grid of `eval_every`.
struct Ran {
    metrics: RunMetrics,
    curve: Vec<f64>,
}

fn run(env: EnvId, c: Combo, seed: u64) -> Ran {
    let mut cfg = Preset::Default.config(env);
    cfg.hyper.engine = Engine::Sync;
    cfg.hyper.replay = c.replay;
    cfg.hyper.per.initial_priority = c.initial;
    cfg.hyper.n_step = c.n_step;
    cfg.hyper.dueling = c.dueling;
    cfg.hyper.seed = seed;
    cfg.budget.until_solved = true;
    cfg.validate().expect("a valid --n-steps");
    let dir = scratch().join(format!("{env}-{}-{seed}", c.label()));
    let rd = RunDir::create(&dir).expect("run directory");
    let opts = RunOptions {
        tensorboard: false,
        ..RunOptions::new(Progress::Hidden)
    };
    let metrics = engine::run(&cfg, &rd, opts, None).expect("run").metrics;
    let points = cfg.budget.max_env_steps / cfg.hyper.eval_every;
    let curve = held_curve(&dir.join("evals.csv"), cfg.hyper.eval_every, points);
    let _ = std::fs::remove_dir_all(&dir);
    Ran { metrics, curve }
}

/// The mean return of the last evaluation at or before each of `points` multiples of
/// `every` env steps (the first evaluation's before it; held after the run stopped).
fn held_curve(evals: &Path, every: u64, points: u64) -> Vec<f64> {
    let steps = csv_column(evals, "env_step").expect("evals.csv");
    let returns = csv_column(evals, "mean_return").expect("evals.csv");
    let first = returns.first().copied().unwrap_or(0.0);
    (1..=points)
        .map(|k| {
            let at = (k * every) as f64;
            steps
                .iter()
                .zip(&returns)
                .take_while(|(s, _)| **s <= at)
                .last()
                .map_or(first, |(_, r)| *r)
        })
        .collect()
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

/// A comma list of values that `parse` reads, or the default.
fn list<T>(
    args: &[String],
    name: &str,
    default: &str,
    parse: impl Fn(&str) -> Option<T>,
) -> Vec<T> {
    flag(args, name)
        .unwrap_or(default)
        .split(',')
        .map(|v| parse(v).unwrap_or_else(|| panic!("{name}: cannot read '{v}'")))
        .collect()
}

/// Every combination asked for, uniform first at each n and head.
fn combos(n_steps: &[u64], duelings: &[bool], initials: &[InitialPriority]) -> Vec<Combo> {
    let mut out = Vec::new();
    for &n_step in n_steps {
        for &dueling in duelings {
            let base = Combo {
                replay: ReplayKind::Uniform,
                initial: InitialPriority::Max,
                n_step,
                dueling,
            };
            out.push(base);
            for &initial in initials {
                out.push(Combo {
                    replay: ReplayKind::Per,
                    initial,
                    ..base
                });
            }
        }
    }
    out
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = flag(&args, "--seeds")
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let plot = flag(&args, "--plot").map(PathBuf::from);
    let n_steps = list(&args, "--n-steps", "1,3", |v| v.parse().ok());
    let duelings = list(&args, "--dueling", "off", |v| match v {
        "off" => Some(false),
        "on" => Some(true),
        _ => None,
    });
    let initials = list(&args, "--initial", "max", |v| match v {
        "max" => Some(InitialPriority::Max),
        "actor" => Some(InitialPriority::Actor),
        _ => None,
    });
    let combos = combos(&n_steps, &duelings, &initials);
    println!(
        "sync engine, default preset per env, seeds 0..={}, until solved (mean greedy eval return >= the env's threshold), one run at a time",
        seeds.saturating_sub(1)
    );
    println!(
        "{:<12} {:<9} {:>3} {:>5} {:>7} {:>24} {:>20} {:>16} {:>10} {:>9} {:>8}",
        "env",
        "replay",
        "n",
        "duel",
        "solved",
        "env steps to solve",
        "seconds to solve",
        "final return",
        "us/update",
        "vs unif",
        "PER us"
    );
    let mut groups = Vec::new();
    let mut figures = Vec::new();
    for env in EnvId::ALL {
        let preset = Preset::Default.config(env);
        let budget = preset.budget.max_env_steps;
        let mut bars = Vec::new();
        let mut curves = Vec::new();
        let mut uniform_cost = None;
        for &c in &combos {
            let (mut steps, mut secs, mut cost, mut per, mut finals, mut runs) = (
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
            );
            for seed in 0..seeds {
                let r = run(env, c, seed);
                let m = &r.metrics;
                if let (Some(s), Some(t)) = (m.env_steps_to_solve, m.seconds_to_solve) {
                    steps.push(s as f64);
                    secs.push(t);
                }
                cost.push(us_per_update(m));
                per.push((m.replay_sample.sum + m.replay_update.sum) / m.updates.max(1) as f64);
                finals.extend(m.final_eval_mean_return);
                runs.push(r.curve);
            }
            let (s, s_lo, s_hi) = spread(&steps);
            let (t, t_lo, t_hi) = spread(&secs);
            let (f, f_lo, f_hi) = spread(&finals);
            let cost = median(&cost).unwrap_or(0.0);
            let ratio = if c.replay == ReplayKind::Uniform {
                uniform_cost = Some(cost);
                "-".to_string()
            } else {
                uniform_cost.map_or("-".into(), |u| format!("{:.2}x", cost / u))
            };
            println!(
                "{:<12} {:<9} {:>3} {:>5} {:>4}/{seeds:<2} {:>24} {:>20} {:>16} {:>10.1} {:>9} {:>8.1}",
                env.spec().gym_id,
                c.replay_name(),
                c.n_step,
                if c.dueling { "on" } else { "off" },
                steps.len(),
                format!("{s:.0} [{s_lo:.0}-{s_hi:.0}]"),
                format!("{t:.2} [{t_lo:.2}-{t_hi:.2}]"),
                format!("{f:.1} [{f_lo:.0}-{f_hi:.0}]"),
                cost,
                ratio,
                median(&per).unwrap_or(0.0),
            );
            bars.push((s, s_lo, s_hi));
            curves.push((c, Band::across(&runs)));
        }
        groups.push(BarGroup {
            label: format!("{} (budget {}k)", env.spec().gym_id, budget / 1000),
            bars,
        });
        figures.push((env, preset.hyper.eval_every, curves));
    }
    let _ = std::fs::remove_dir_all(scratch());
    if let Some(dir) = plot {
        draw(&dir, seeds, &n_steps, &combos, &groups, &figures);
    }
}

/// The bar chart of env steps to solve, and per env a panel per n of evaluation curves.
fn draw(
    dir: &Path,
    seeds: u64,
    n_steps: &[u64],
    combos: &[Combo],
    groups: &[BarGroup],
    figures: &[EnvCurves],
) {
    std::fs::create_dir_all(dir).expect("plot directory");
    let path = dir.join("env_study.png");
    let series: Vec<String> = combos.iter().map(Combo::label).collect();
    bar_chart(
        &path,
        &format!(
            "Env steps to solve, default preset, seeds 0..={} (median, min-max)",
            seeds.saturating_sub(1)
        ),
        "env steps to solve",
        &series.iter().map(String::as_str).collect::<Vec<_>>(),
        groups,
        None,
    )
    .expect("figure");
    println!("figure {}", path.display());
    for (env, every, curves) in figures {
        let panels: Vec<Panel> = n_steps
            .iter()
            .map(|&n| Panel {
                title: format!("n = {n}"),
                x_label: format!("evaluation (every {every} env steps)"),
                y_label: "mean greedy return".into(),
                lines: curves
                    .iter()
                    .filter(|(c, _)| c.n_step == n)
                    .map(|(c, band)| Line {
                        label: c.label(),
                        band: band.clone(),
                    })
                    .collect(),
            })
            .collect();
        let name = env
            .spec()
            .gym_id
            .split('-')
            .next()
            .unwrap_or("env")
            .to_lowercase();
        let path = dir.join(format!("env_study_{name}.png"));
        line_panels(
            &path,
            &format!(
                "{}: periodic evaluations, mean and one sigma over seeds 0..={} (held once solved)",
                env.spec().gym_id,
                seeds.saturating_sub(1)
            ),
            &panels,
            n_steps.len(),
        )
        .expect("figure");
        println!("figure {}", path.display());
    }
}
