//! The sweep's grid: which runs it holds, where each one lives on disk, and the
//! description stored beside them so that a resumed sweep is the same sweep.

use super::StudyError;
use crate::config::{Engine, Preset, TrainConfig};
use crate::replay::ReplayKind;
use crate::tabular::QLearnConfig;
use dqn_common::Schedule;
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
    /// Checks the values, naming the spec field at fault.
    pub fn validate(&self) -> Result<(), StudyError> {
        let bad = |field, problem: &str| {
            Err(StudyError::Invalid {
                field,
                problem: problem.to_string(),
            })
        };
        if self.episodes == 0 {
            return bad("episodes", "must be >= 1");
        }
        if self.max_env_steps == 0 {
            return bad("max_env_steps", "must be >= 1");
        }
        if self.seeds == 0 {
            return bad("seeds", "must be >= 1");
        }
        if self.qlearn_episodes == Some(0) {
            return bad(
                "qlearn_episodes",
                "must be >= 1 (or leave the tabular baseline out)",
            );
        }
        if self.schedules.is_empty() && self.qlearn_episodes.is_none() {
            return bad(
                "schedules",
                "nothing to run: give schedules or keep the tabular baseline",
            );
        }
        if !self.schedules.is_empty() && self.replays.is_empty() {
            return bad("replays", "is empty");
        }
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
        let mut c = self.preset.config();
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
        let field = |s: SweepSpec| match s.validate() {
            Err(StudyError::Invalid { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        let mut s = spec();
        s.seeds = 0;
        assert_eq!(field(s), "seeds");
        let mut s = spec();
        s.replays.clear();
        assert_eq!(field(s), "replays");
    }
}
