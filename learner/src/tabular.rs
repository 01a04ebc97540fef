//! Tabular Q-learning on a discretised CartPole state: the study's baseline (its Section 3).

use crate::engine::outcome::StopReason;
use crate::progress::Progress;
use crate::rundir::{IoError, RunDir, Short};
use dqn_env::cartpole::{NUM_ACTIONS, OBS_DIM, SPEC};
use dqn_env::{CartPole, Env, EnvError, Observation};
use dqn_rollout::Schedule;
use dqn_rollout::seed::{self, Stream};
use rand::RngExt;
use std::collections::VecDeque;
use std::time::Instant;

/// Why a discretiser was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DiscretiserError {
    /// Not one bin count and one range per state component.
    #[error("need {OBS_DIM} bin counts and {OBS_DIM} ranges, got {bins} and {ranges}")]
    Arity {
        /// Bin counts given.
        bins: usize,
        /// Ranges given.
        ranges: usize,
    },
    /// A component with zero bins.
    #[error("component {0} has 0 bins; every component needs at least 1")]
    ZeroBins(usize),
    /// A range that is empty, reversed or not finite.
    #[error("component {index}: range {lo}:{hi} must be finite with lo < hi")]
    BadRange {
        /// Component index.
        index: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// More cells than a table should hold.
    #[error("{0} cells is too many for a Q-table (limit 10^7)")]
    TooManyCells(u128),
}

/// Why a tabular run failed.
#[derive(Debug, thiserror::Error)]
pub enum TabularError {
    /// The grid was refused.
    #[error(transparent)]
    Grid(#[from] DiscretiserError),
    /// The environment was misused (a bug, reported instead of hidden).
    #[error("environment: {0}")]
    Env(#[from] EnvError),
    /// Writing the run directory failed.
    #[error(transparent)]
    Io(#[from] IoError),
}

impl TabularError {
    /// True when the error is the user's input (exit code 2).
    pub fn is_usage(&self) -> bool {
        matches!(self, Self::Grid(_))
    }
}

/// Maps an observation to one cell of a grid: each component is clipped to its range and
/// cut into equal bins.
#[derive(Debug, Clone, PartialEq)]
pub struct Discretiser {
    bins: [usize; OBS_DIM],
    ranges: [(f64, f64); OBS_DIM],
}

impl Discretiser {
    /// A grid of `bins[i]` cells over `ranges[i]` for component `i`.
    pub fn new(bins: &[usize], ranges: &[(f64, f64)]) -> Result<Self, DiscretiserError> {
        if bins.len() != OBS_DIM || ranges.len() != OBS_DIM {
            return Err(DiscretiserError::Arity {
                bins: bins.len(),
                ranges: ranges.len(),
            });
        }
        let mut cells: u128 = 1;
        for (i, (&b, &(lo, hi))) in bins.iter().zip(ranges).enumerate() {
            if b == 0 {
                return Err(DiscretiserError::ZeroBins(i));
            }
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(DiscretiserError::BadRange { index: i, lo, hi });
            }
            cells = cells.saturating_mul(b as u128);
        }
        if cells > 10_000_000 {
            return Err(DiscretiserError::TooManyCells(cells));
        }
        Ok(Self {
            bins: std::array::from_fn(|i| bins[i]),
            ranges: std::array::from_fn(|i| ranges[i]),
        })
    }

    /// Number of cells in the grid.
    pub fn cells(&self) -> usize {
        self.bins.iter().product()
    }

    /// The cell of an observation (row-major over the components).
    pub fn cell(&self, obs: &Observation) -> usize {
        let mut index = 0;
        for ((&v, &(lo, hi)), &b) in obs.iter().zip(&self.ranges).zip(&self.bins) {
            let frac = ((f64::from(v) - lo) / (hi - lo)).clamp(0.0, 1.0);
            let bin = ((frac * b as f64) as usize).min(b - 1);
            index = index * b + bin;
        }
        index
    }
}

/// Hyperparameters of one tabular run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct QLearnConfig {
    /// Episodes to run.
    pub episodes: u64,
    /// Exploration schedule over global env steps.
    pub schedule: Schedule,
    /// Learning rate of the Bellman update.
    pub alpha: f64,
    /// Discount factor.
    pub gamma: f64,
    /// Bins per state component.
    pub bins: Vec<usize>,
    /// `(lo, hi)` clip range per state component.
    pub ranges: Vec<(f64, f64)>,
    /// Root seed of every random stream.
    pub seed: u64,
}

impl Default for QLearnConfig {
    /// The `learner qlearn` defaults: the study's grid of 1 x 1 x 6 x 12 cells.
    fn default() -> Self {
        Self {
            episodes: 10_000,
            schedule: Schedule {
                decay: dqn_rollout::schedule::Decay::Exp {
                    base: dqn_rollout::schedule::DEFAULT_EXP_BASE,
                },
                min: 0.0,
            },
            alpha: 0.1,
            gamma: 0.99,
            bins: vec![1, 1, 6, 12],
            ranges: vec![
                (-2.4, 2.4),
                (-3.0, 3.0),
                (-0.2095, 0.2095),
                (-0.8727, 0.8727),
            ],
            seed: 0,
        }
    }
}

/// One finished episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRecord {
    /// 0-based episode index.
    pub episode: u64,
    /// Sum of rewards.
    pub ret: f64,
    /// Steps taken.
    pub length: u32,
    /// Epsilon at the episode's last step.
    pub epsilon: f64,
}

/// A Q-table with its discretiser.
#[derive(Debug, Clone)]
pub struct TabularAgent {
    grid: Discretiser,
    q: Vec<[f64; NUM_ACTIONS]>,
}

impl TabularAgent {
    /// An all-zero table over `grid`.
    pub fn new(grid: Discretiser) -> Self {
        let cells = grid.cells();
        Self {
            grid,
            q: vec![[0.0; NUM_ACTIONS]; cells],
        }
    }

    /// The greedy action in `obs`'s cell (0 on ties).
    pub fn greedy(&self, obs: &Observation) -> u32 {
        let q = self.q[self.grid.cell(obs)];
        u32::from(q[1] > q[0])
    }

    /// Q(s, a) <- Q(s, a) + alpha (target - Q(s, a)), with target `r` when `terminated`
    /// and `r + gamma max_a' Q(s', a')` otherwise (truncation still bootstraps).
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        obs: &Observation,
        action: u32,
        reward: f64,
        next_obs: &Observation,
        terminated: bool,
        alpha: f64,
        gamma: f64,
    ) {
        let next = self.q[self.grid.cell(next_obs)];
        let target = if terminated {
            reward
        } else {
            reward + gamma * next[0].max(next[1])
        };
        let q = &mut self.q[self.grid.cell(obs)][action as usize];
        *q += alpha * (target - *q);
    }
}

/// Runs tabular Q-learning, calling `on_episode` after every episode; a termination
/// signal ends it after the episode in progress.
pub fn run(
    cfg: &QLearnConfig,
    mut on_episode: impl FnMut(&EpisodeRecord) -> Result<(), IoError>,
) -> Result<TabularAgent, TabularError> {
    let grid = Discretiser::new(&cfg.bins, &cfg.ranges)?;
    let mut agent = TabularAgent::new(grid);
    let mut env = CartPole::new();
    let mut reset_rng = seed::rng(cfg.seed, Stream::EnvReset, 0);
    let mut explore_rng = seed::rng(cfg.seed, Stream::Explore, 0);
    let mut t: u64 = 0;
    for episode in 0..cfg.episodes {
        let mut obs = env.reset(&mut reset_rng);
        let mut ret = 0.0;
        let mut epsilon;
        loop {
            epsilon = cfg.schedule.epsilon(t);
            let action = if explore_rng.random::<f64>() < epsilon {
                explore_rng.random_range(0..NUM_ACTIONS as u32)
            } else {
                agent.greedy(&obs)
            };
            let out = env.step(action)?;
            t += 1;
            ret += f64::from(out.reward);
            agent.update(
                &obs,
                action,
                f64::from(out.reward),
                &out.obs,
                out.terminated,
                cfg.alpha,
                cfg.gamma,
            );
            obs = out.obs;
            if out.terminated || out.truncated {
                break;
            }
        }
        on_episode(&EpisodeRecord {
            episode,
            ret,
            length: env.episode_steps(),
            epsilon,
        })?;
        if dqn_os::signal::termination_requested() {
            break;
        }
    }
    Ok(agent)
}

/// Summary of a tabular run, written as `metrics.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QLearnSummary {
    /// Why it ended: its episode budget, or a signal.
    pub stop_reason: StopReason,
    /// Episodes run.
    pub episodes: u64,
    /// Env steps taken.
    pub env_steps: u64,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
    /// Mean return of the last 100 episodes.
    pub final_mean_return_100: f64,
    /// Best 100-episode mean return.
    pub best_mean_return_100: f64,
    /// Some 100-episode mean reached 475.
    pub solved: bool,
    /// Episodes at which the 100-episode mean first reached 475.
    pub episodes_to_solve: Option<u64>,
}

/// Runs `cfg`, writing config.json, episodes.csv and metrics.json into `dir`.
pub fn run_in_dir(
    cfg: &QLearnConfig,
    dir: &RunDir,
    progress: Progress,
) -> Result<QLearnSummary, TabularError> {
    dir.write_json("config.json", &cfg)?;
    let mut csv = dir.csv("episodes.csv", &["episode", "return", "length", "epsilon"])?;
    let bar = progress.bar(cfg.episodes, "episodes");
    let start = Instant::now();
    let mut window: VecDeque<f64> = VecDeque::with_capacity(100);
    let mut sum = 0.0;
    let mut env_steps = 0;
    let mut best = f64::MIN;
    let mut solved_at = None;
    let mut episodes = 0;
    run(cfg, |r: &EpisodeRecord| {
        csv.row(&[&r.episode, &r.ret, &r.length, &Short(r.epsilon)])?;
        episodes = r.episode + 1;
        env_steps += u64::from(r.length);
        window.push_back(r.ret);
        sum += r.ret;
        if window.len() > 100 {
            sum -= window.pop_front().unwrap_or(0.0);
        }
        let mean = sum / window.len() as f64;
        if window.len() == 100 {
            best = best.max(mean);
            if mean >= SPEC.reward_threshold && solved_at.is_none() {
                solved_at = Some(r.episode + 1);
            }
        }
        bar.inc(1);
        if r.episode.is_multiple_of(50) {
            bar.set_message(format!("mean100 {mean:.1} eps {:.3}", r.epsilon));
        }
        Ok(())
    })?;
    csv.flush()?;
    bar.finish_and_clear();
    let summary = QLearnSummary {
        stop_reason: if episodes < cfg.episodes {
            StopReason::Interrupted
        } else {
            StopReason::Budget
        },
        episodes,
        env_steps,
        wall_seconds: start.elapsed().as_secs_f64(),
        final_mean_return_100: sum / window.len().max(1) as f64,
        best_mean_return_100: if best == f64::MIN {
            sum / window.len().max(1) as f64
        } else {
            best
        },
        solved: solved_at.is_some(),
        episodes_to_solve: solved_at,
    };
    dir.write_json("metrics.json", &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Discretiser {
        Discretiser::new(
            &[1, 1, 6, 12],
            &[(-2.4, 2.4), (-3.0, 3.0), (-0.21, 0.21), (-0.87, 0.87)],
        )
        .expect("grid")
    }

    fn obs(v: [f32; OBS_DIM]) -> Observation {
        let mut o = Observation::default();
        o[..OBS_DIM].copy_from_slice(&v);
        o
    }

    #[test]
    fn cells_clip_and_cover_the_grid() {
        let g = grid();
        assert_eq!(g.cells(), 72);
        assert_eq!(g.cell(&obs([0.0, 0.0, -1.0, -9.0])), 0);
        assert_eq!(g.cell(&obs([0.0, 0.0, 1.0, 9.0])), 71);
        assert_eq!(g.cell(&obs([0.0, 0.0, 0.0, 0.0])), 3 * 12 + 6);
    }

    #[test]
    fn bad_grids_are_refused() {
        let r = [(-1.0, 1.0); 4];
        assert!(matches!(
            Discretiser::new(&[1, 1, 1], &r),
            Err(DiscretiserError::Arity { .. })
        ));
        assert_eq!(
            Discretiser::new(&[1, 0, 1, 1], &r),
            Err(DiscretiserError::ZeroBins(1))
        );
        let mut bad = r;
        bad[2] = (1.0, 1.0);
        assert!(matches!(
            Discretiser::new(&[1, 1, 1, 1], &bad),
            Err(DiscretiserError::BadRange { index: 2, .. })
        ));
        assert!(matches!(
            Discretiser::new(&[1000, 1000, 1000, 1], &r),
            Err(DiscretiserError::TooManyCells(_))
        ));
    }

    #[test]
    fn bellman_update_respects_terminated() {
        let mut a = TabularAgent::new(grid());
        let s = obs([0.0, 0.0, 0.0, 0.0]);
        let s2 = obs([0.0, 0.0, 0.1, 0.5]);
        a.q[a.grid.cell(&s2)] = [2.0, 4.0];
        a.update(&s, 1, 1.0, &s2, false, 0.5, 0.9);
        assert!((a.q[a.grid.cell(&s)][1] - 0.5 * (1.0 + 0.9 * 4.0)).abs() < 1e-12);
        let mut b = TabularAgent::new(grid());
        b.q[b.grid.cell(&s2)] = [2.0, 4.0];
        b.update(&s, 1, 1.0, &s2, true, 0.5, 0.9);
        assert!((b.q[b.grid.cell(&s)][1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn runs_are_deterministic_and_learn() {
        let cfg = QLearnConfig {
            episodes: 600,
            schedule: "exp:0.999".parse().expect("schedule"),
            alpha: 0.1,
            gamma: 0.99,
            bins: vec![1, 1, 6, 12],
            ranges: vec![(-2.4, 2.4), (-3.0, 3.0), (-0.21, 0.21), (-0.87, 0.87)],
            seed: 3,
        };
        let collect = || {
            let mut v = Vec::new();
            run(&cfg, |r| {
                v.push(*r);
                Ok(())
            })
            .expect("run");
            v
        };
        let a = collect();
        assert_eq!(a, collect());
        let mean = |s: &[EpisodeRecord]| s.iter().map(|r| r.ret).sum::<f64>() / s.len() as f64;
        assert!(
            mean(&a[500..]) > 2.0 * mean(&a[..50]),
            "{} vs {}",
            mean(&a[500..]),
            mean(&a[..50])
        );
    }
}
