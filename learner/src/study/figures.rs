//! The study's figures, redrawn from a sweep with a mean line and a band of one standard
//! deviation across seeds. Schedule figures use uniform replay (the study's DQN setting
//! for them) when the sweep has it.

use super::StudyError;
use super::aggregate::{Band, cumulative, moving_average};
use super::grid::SweepSpec;
use super::load::{self, RunResult};
use super::plot::{Line, Panel, line_panels};
use crate::replay::ReplayKind;
use dqn_rollout::Schedule;
use dqn_rollout::schedule::Decay;
use std::path::{Path, PathBuf};

/// Moving-average window of DQN reward curves, in episodes.
pub const DQN_WINDOW: usize = 20;
/// Moving-average window of the tabular reward curve, in episodes.
pub const QLEARN_WINDOW: usize = 100;

fn band_of(runs: &[RunResult], f: impl Fn(&[f64]) -> Vec<f64>) -> Band {
    let curves: Vec<Vec<f64>> = runs.iter().map(|r| f(&r.returns)).collect();
    Band::across(&curves)
}

/// The schedule figures' replay: uniform if swept, else the first swept.
fn schedule_replay(spec: &SweepSpec) -> Option<ReplayKind> {
    if spec.replays.contains(&ReplayKind::Uniform) {
        Some(ReplayKind::Uniform)
    } else {
        spec.replays.first().copied()
    }
}

/// The first swept schedule of each of linear, log, inverse and sin, in that order.
fn shape_family(spec: &SweepSpec) -> Vec<Schedule> {
    let kind = |s: &Schedule| match s.decay {
        Decay::Linear { .. } => Some(0),
        Decay::Log { .. } => Some(1),
        Decay::Inverse { .. } => Some(2),
        Decay::Sin { .. } => Some(3),
        Decay::Exp { .. } | Decay::Const { .. } => None,
    };
    (0..4)
        .filter_map(|k| spec.schedules.iter().find(|s| kind(s) == Some(k)).copied())
        .collect()
}

/// The replay figure's schedule: the study's `exp:0.9999` if swept, else the first.
fn replay_schedule(spec: &SweepSpec) -> Option<Schedule> {
    spec.schedules
        .iter()
        .find(|s| s.to_string() == "exp:0.9999")
        .or(spec.schedules.first())
        .copied()
}

struct Figures<'a> {
    root: &'a Path,
    spec: &'a SweepSpec,
    out: PathBuf,
    written: Vec<PathBuf>,
}

impl Figures<'_> {
    fn cell(&self, replay: ReplayKind, s: &Schedule) -> Result<Vec<RunResult>, StudyError> {
        load::dqn_cell(self.root, self.spec, replay, s)
    }

    fn draw(&mut self, name: &str, title: &str, panels: Vec<Panel>) -> Result<(), StudyError> {
        let panels: Vec<Panel> = panels.into_iter().filter(|p| !p.lines.is_empty()).collect();
        if panels.is_empty() {
            return Ok(());
        }
        let path = self.out.join(name);
        let cols = if panels.len() >= 4 { 2 } else { panels.len() };
        line_panels(&path, title, &panels, cols)?;
        self.written.push(path);
        Ok(())
    }

    fn qlearn(&mut self) -> Result<(), StudyError> {
        let runs = load::qlearn_runs(self.root, self.spec)?;
        if runs.is_empty() {
            return Ok(());
        }
        let panel = Panel {
            title: format!("schedule {}", self.spec.qlearn_schedule),
            x_label: "episode".into(),
            y_label: "reward".into(),
            lines: vec![
                Line {
                    label: "reward per episode".into(),
                    band: band_of(&runs, <[f64]>::to_vec),
                },
                Line {
                    label: format!("moving average ({QLEARN_WINDOW})"),
                    band: band_of(&runs, |r| moving_average(r, QLEARN_WINDOW)),
                },
            ],
        };
        self.draw("qlearn_reward.png", "Tabular Q-learning", vec![panel])
    }

    fn exp_family(&mut self, replay: ReplayKind) -> Result<(), StudyError> {
        let mut lines = Vec::new();
        for s in &self.spec.schedules {
            if let Decay::Exp { base } = s.decay {
                let runs = self.cell(replay, s)?;
                if !runs.is_empty() {
                    lines.push(Line {
                        label: format!("B = {base}"),
                        band: band_of(&runs, cumulative),
                    });
                }
            }
        }
        let panel = Panel {
            title: format!("epsilon = B^t, {} replay", replay.name()),
            x_label: "episode".into(),
            y_label: "cumulative reward".into(),
            lines,
        };
        self.draw("exp_cumulative.png", "DQN: exponential decay", vec![panel])
    }

    fn per_shape(
        &mut self,
        replay: ReplayKind,
        name: &str,
        title: &str,
        cumulative_curve: bool,
    ) -> Result<(), StudyError> {
        let mut panels = Vec::new();
        for s in shape_family(self.spec) {
            let runs = self.cell(replay, &s)?;
            let band = if cumulative_curve {
                band_of(&runs, cumulative)
            } else {
                band_of(&runs, |r| moving_average(r, DQN_WINDOW))
            };
            panels.push(Panel {
                title: s.to_string(),
                x_label: "episode".into(),
                y_label: if cumulative_curve {
                    "cumulative reward".into()
                } else {
                    format!("reward, moving average ({DQN_WINDOW})")
                },
                lines: if runs.is_empty() {
                    Vec::new()
                } else {
                    vec![Line {
                        label: format!("{} replay", replay.name()),
                        band,
                    }]
                },
            });
        }
        self.draw(name, title, panels)
    }

    fn replays(&mut self) -> Result<(), StudyError> {
        let Some(s) = replay_schedule(self.spec) else {
            return Ok(());
        };
        let mut lines = Vec::new();
        for &replay in &self.spec.replays {
            let runs = self.cell(replay, &s)?;
            if !runs.is_empty() {
                lines.push(Line {
                    label: match replay {
                        ReplayKind::None => "no replay".into(),
                        ReplayKind::Uniform => "uniform replay".into(),
                        ReplayKind::Per => "prioritized replay".into(),
                    },
                    band: band_of(&runs, |r| moving_average(r, DQN_WINDOW)),
                });
            }
        }
        let panel = Panel {
            title: format!("schedule {s}"),
            x_label: "episode".into(),
            y_label: format!("reward, moving average ({DQN_WINDOW})"),
            lines,
        };
        self.draw("replay_comparison.png", "DQN: replay", vec![panel])
    }
}

/// Draws every figure the sweep under `root` has data for into `root/plots/`; returns
/// the PNGs written.
pub fn write_all(root: &Path, spec: &SweepSpec) -> Result<Vec<PathBuf>, StudyError> {
    let out = root.join("plots");
    std::fs::create_dir_all(&out).map_err(crate::rundir::IoError::at("creating", &out))?;
    let mut f = Figures {
        root,
        spec,
        out,
        written: Vec::new(),
    };
    f.qlearn()?;
    if let Some(replay) = schedule_replay(spec) {
        f.exp_family(replay)?;
        f.per_shape(
            replay,
            "schedules_cumulative.png",
            "DQN: linear, logarithmic, inverse and sinusoidal decay",
            true,
        )?;
    }
    f.replays()?;
    if spec.replays.contains(&ReplayKind::Per) {
        f.per_shape(
            ReplayKind::Per,
            "per_schedules.png",
            "DQN with prioritized replay, by schedule",
            false,
        )?;
    }
    Ok(f.written)
}
