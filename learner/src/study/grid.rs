//! The sweep's grid: which runs it holds, where each one lives on disk, and the
//! description stored beside them so that a resumed sweep is the same sweep.

use super::StudyError;
use crate::config::{Engine, Preset, TrainConfig};
use crate::replay::ReplayKind;
use crate::tabular::QLearnConfig;
use dqn_env::EnvId;
use dqn_rollout::Schedule;
use std::path::{Path, PathBuf};

/// The study's seven schedules, with its parameters.
pub const STUDY_SCHEDULES: [&str; 7] = [
    "exp:0.999",
    "exp:0.9999",
    "exp:0.99999",
    "linear:25000",
    "log:10",
    "inverse:0.003",
    "sin:0.9999:0.5",
];

/// Everything that decides a sweep's runs, stored as `sweep.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SweepSpec {
    /// Environment of every DQN run (sweeps written before there was a choice are
    /// CartPole's).
    #[serde(default)]
    pub env: EnvId,
    /// Hyperparameters every DQN run starts from (the sync engine is forced).
    pub preset: Preset,
    /// Training episodes per DQN run.
    pub episodes: u64,
    /// Env-step cap per DQN run (a safety net; `episodes` normally ends a run).
    pub max_env_steps: u64,
    /// Seeds 0..seeds of every cell.
    pub seeds: u64,
    /// Exploration schedules.
    pub schedules: Vec<Schedule>,
    /// Replay kinds.
    pub replays: Vec<ReplayKind>,
    /// Episodes per tabular Q-learning run (None: no tabular baseline).
    pub qlearn_episodes: Option<u64>,
    /// The tabular baseline's schedule.
    pub qlearn_schedule: Schedule,
}

/// Most training episodes per run.
pub const MAX_EPISODES: u64 = 1_000_000_000;
/// Most seeds per cell.
pub const MAX_SEEDS: u64 = 10_000;
/// Most runs at a time.
pub const MAX_JOBS: u64 = 1024;

/// The first item of `items` that appears again later, if any.
fn first_duplicate<T: PartialEq>(items: &[T]) -> Option<&T> {
    items
        .iter()
        .enumerate()
        .find(|(i, a)| items[i + 1..].contains(a))
        .map(|(_, a)| a)
}

/// One run of the grid.
#[derive(Debug, Clone, PartialEq)]
pub enum Job {
    /// A DQN run with the sync engine.
    Dqn {
        /// Exploration schedule.
        schedule: Schedule,
        /// Replay kind.
        replay: ReplayKind,
        /// Seed.
        seed: u64,
    },
    /// A tabular Q-learning run.
    QLearn {
        /// Seed.
        seed: u64,
    },
}

/// A schedule spec as a directory name (`exp:0.9999` -> `exp_0.9999`).
pub fn schedule_slug(s: &Schedule) -> String {
    s.to_string()
        .chars()
        .map(|c| if matches!(c, ':' | ',' | '=') { '_' } else { c })
        .collect()
}

/// Where the runs of one (replay, schedule) cell live under `root`.
pub fn cell_dir(root: &Path, replay: ReplayKind, schedule: &Schedule) -> PathBuf {
    root.join("dqn")
        .join(replay.name())
        .join(schedule_slug(schedule))
}

/// Where the tabular runs live under `root`.
pub fn qlearn_dir(root: &Path) -> PathBuf {
    root.join("qlearn")
}

impl SweepSpec {
    /// Checks the values, naming the spec field at fault, then each run's config and the
    /// memory of `jobs` runs at once.
    pub fn validate(&self, jobs: usize) -> Result<(), StudyError> {
        let bad = |field, problem: String| Err(StudyError::Invalid { field, problem });
        let range = |field, v: u64, max: u64| {
            if (1..=max).contains(&v) {
                Ok(())
            } else {
                bad(field, format!("{v} must be in 1..={max}"))
            }
        };
        range("episodes", self.episodes, MAX_EPISODES)?;
        range(
            "max_env_steps",
            self.max_env_steps,
            crate::config::MAX_STEPS,
        )?;
        range("seeds", self.seeds, MAX_SEEDS)?;
        range("jobs", jobs as u64, MAX_JOBS)?;
        if let Some(q) = self.qlearn_episodes {
            range("qlearn_episodes", q, MAX_EPISODES)?;
        }
        if self.schedules.is_empty() && self.qlearn_episodes.is_none() {
            return bad(
                "schedules",
                "nothing to run: give schedules or keep the tabular baseline".into(),
            );
        }
        if !self.schedules.is_empty() && self.replays.is_empty() {
            return bad("replays", "is empty".into());
        }
        let specs: Vec<String> = self.schedules.iter().map(ToString::to_string).collect();
        if let Some(d) = first_duplicate(&specs) {
            return bad("schedules", format!("{d} is given twice"));
        }
        if let Some(d) = first_duplicate(&self.replays) {
            return bad("replays", format!("{} is given twice", d.name()));
        }
        let mut needs = 0u64;
        for &replay in &self.replays {
            for &schedule in &self.schedules {
                let cfg = self.train_config(schedule, replay, 0);
                cfg.validate().map_err(crate::engine::RunError::from)?;
                let shape = cfg.hyper.net_shape().map_err(|e| StudyError::Invalid {
                    field: "preset",
                    problem: e.to_string(),
                })?;
                needs = needs.max(crate::config::memory::total(
                    &crate::config::memory::estimate(&cfg, &shape),
                ));
            }
        }
        let parallel = needs.saturating_mul(jobs.min(self.jobs().len()).max(1) as u64);
        dqn_os::memory::ensure(parallel).map_err(|e| StudyError::Invalid {
            field: "jobs",
            problem: format!("{jobs} runs at once: {e}"),
        })?;
        Ok(())
    }

    /// Every run of the grid: DQN cells in (replay, schedule, seed) order, then tabular.
    pub fn jobs(&self) -> Vec<Job> {
        let mut jobs = Vec::new();
        for &replay in &self.replays {
            for &schedule in &self.schedules {
                for seed in 0..self.seeds {
                    jobs.push(Job::Dqn {
                        schedule,
                        replay,
                        seed,
                    });
                }
            }
        }
        if self.qlearn_episodes.is_some() {
            jobs.extend((0..self.seeds).map(|seed| Job::QLearn { seed }));
        }
        jobs
    }

    /// The resolved config of a DQN job.
    pub fn train_config(&self, schedule: Schedule, replay: ReplayKind, seed: u64) -> TrainConfig {
        let mut c = self.preset.config(self.env);
        c.hyper.engine = Engine::Sync;
        c.hyper.schedule = schedule;
        c.hyper.replay = replay;
        c.hyper.seed = seed;
        c.budget.max_episodes = Some(self.episodes);
        c.budget.max_env_steps = self.max_env_steps;
        c
    }

    /// The config of a tabular job (the `learner qlearn` defaults otherwise).
    pub fn qlearn_config(&self, episodes: u64, seed: u64) -> QLearnConfig {
        QLearnConfig {
            episodes,
            schedule: self.qlearn_schedule,
            seed,
            ..QLearnConfig::default()
        }
    }
}

impl Job {
    /// The job's run directory under `root`.
    pub fn dir(&self, root: &Path) -> PathBuf {
        match self {
            Self::Dqn {
                schedule,
                replay,
                seed,
            } => cell_dir(root, *replay, schedule).join(format!("seed{seed}")),
            Self::QLearn { seed } => qlearn_dir(root).join(format!("seed{seed}")),
        }
    }

    /// A short human name, e.g. `per exp:0.9999 seed 3`.
    pub fn label(&self) -> String {
        match self {
            Self::Dqn {
                schedule,
                replay,
                seed,
            } => format!("{} {schedule} seed {seed}", replay.name()),
            Self::QLearn { seed } => format!("qlearn seed {seed}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> SweepSpec {
        SweepSpec {
            env: EnvId::CartPole,
            preset: Preset::Paper,
            episodes: 10,
            max_env_steps: 5000,
            seeds: 2,
            schedules: STUDY_SCHEDULES
                .iter()
                .map(|s| s.parse().expect("study schedule"))
                .collect(),
            replays: vec![ReplayKind::None, ReplayKind::Uniform, ReplayKind::Per],
            qlearn_episodes: Some(100),
            qlearn_schedule: "exp:0.9999".parse().expect("schedule"),
        }
    }

    #[test]
    fn the_study_grid_has_every_cell_once_in_its_own_directory() {
        let s = spec();
        let jobs = s.jobs();
        assert_eq!(jobs.len(), 7 * 3 * 2 + 2);
        let dirs: std::collections::HashSet<_> =
            jobs.iter().map(|j| j.dir(Path::new("r"))).collect();
        assert_eq!(dirs.len(), jobs.len());
        assert!(dirs.contains(Path::new("r/dqn/per/sin_0.9999_0.5/seed1")));
        assert!(dirs.contains(Path::new("r/qlearn/seed0")));
    }

    #[test]
    fn dqn_jobs_use_the_sync_engine_and_the_episode_budget() {
        let s = spec();
        let c = s.train_config(s.schedules[3], ReplayKind::Per, 4);
        assert_eq!(c.hyper.engine, Engine::Sync);
        assert_eq!(c.budget.max_episodes, Some(10));
        assert_eq!((c.hyper.seed, c.hyper.replay), (4, ReplayKind::Per));
        assert_eq!(c.hyper.schedule.to_string(), "linear:25000");
        c.validate().expect("valid");
    }

    #[test]
    fn the_stored_description_reads_back_unchanged() {
        let s = spec();
        let json = serde_json::to_string(&s).expect("serialises");
        let back: SweepSpec = serde_json::from_str(&json).expect("parses back");
        assert_eq!(back, s);
    }

    #[test]
    fn bad_specs_name_their_field() {
        let field = |s: SweepSpec| match s.validate(2) {
            Err(StudyError::Invalid { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        let mut s = spec();
        s.seeds = 0;
        assert_eq!(field(s), "seeds");
        let mut s = spec();
        s.seeds = u64::MAX;
        assert_eq!(field(s), "seeds");
        let mut s = spec();
        s.replays.clear();
        assert_eq!(field(s), "replays");
        let mut s = spec();
        s.replays = vec![ReplayKind::None, ReplayKind::None];
        assert_eq!(field(s), "replays");
        let mut s = spec();
        s.schedules.push(s.schedules[0]);
        assert_eq!(field(s), "schedules");
    }
}
