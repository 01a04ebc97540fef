//! `learner curves`: the learning curves of finished runs as one figure, and what each
//! run reached. Each run's curve is the mean return of its latest `--window` training
//! episodes, read at every `--every` env steps from its `episodes.csv`; a group's curve
//! is the mean of its runs' with a band of one standard deviation. Any run directory
//! will do (an external env's, whose returns are the actors' episodes, most of all).

use super::Error;
use crate::study::aggregate::Band;
use crate::study::load::csv_column;
use crate::study::plot::{Line, Panel, line_panels};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct CurvesArgs {
    /// The figure to write (PNG); an existing file is not overwritten.
    #[arg(long, value_name = "FILE.png")]
    out: PathBuf,
    /// A group of runs, NAME=DIR[,DIR...]: one curve (mean and band over its runs) per
    /// group; give it once per group.
    #[arg(long = "group", value_name = "NAME=DIR,...", required = true, value_parser = parse_group)]
    groups: Vec<Group>,
    /// Episodes in each running mean.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    window: u64,
    /// Env steps between a curve's points.
    #[arg(long, default_value_t = 5_000, value_parser = clap::value_parser!(u64).range(1..))]
    every: u64,
    /// A return to reach: each run's first env step where its running mean is at least
    /// this is printed too.
    #[arg(long, allow_negative_numbers = true)]
    target: Option<f64>,
    /// The figure's title.
    #[arg(long, default_value = "Mean return of the latest training episodes")]
    title: String,
}

/// A named group of run directories.
#[derive(Debug, Clone)]
struct Group {
    name: String,
    dirs: Vec<PathBuf>,
}

fn parse_group(s: &str) -> Result<Group, String> {
    let (name, dirs) = s
        .split_once('=')
        .ok_or_else(|| format!("'{s}' is not NAME=DIR[,DIR...]"))?;
    let dirs: Vec<PathBuf> = dirs
        .split(',')
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .collect();
    if name.is_empty() || dirs.is_empty() {
        return Err(format!("'{s}' needs a name and at least one run directory"));
    }
    Ok(Group {
        name: name.to_string(),
        dirs,
    })
}

/// One run's episodes: the env step each ended at, and its return.
struct Episodes {
    steps: Vec<f64>,
    returns: Vec<f64>,
}

impl Episodes {
    fn read(dir: &Path) -> Result<Self, Error> {
        let path = dir.join("episodes.csv");
        let steps = csv_column(&path, "env_step")?;
        let returns = csv_column(&path, "return")?;
        if steps.is_empty() {
            return Err(Error::Usage(format!(
                "{}: no episode finished in this run",
                path.display()
            )));
        }
        Ok(Self { steps, returns })
    }

    /// The mean return of the latest `window` episodes ended by each episode.
    fn running(&self, window: usize) -> Vec<f64> {
        let mut sum = 0.0;
        (0..self.returns.len())
            .map(|i| {
                sum += self.returns[i];
                if i >= window {
                    sum -= self.returns[i - window];
                }
                sum / (i + 1).min(window) as f64
            })
            .collect()
    }

    /// The running mean at every `every` env steps, up to the last episode's end.
    fn curve(&self, window: usize, every: u64) -> Vec<f64> {
        let running = self.running(window);
        let last = self.steps.last().copied().unwrap_or(0.0);
        let mut out = Vec::new();
        let mut i = 0;
        let mut at = every as f64;
        while at <= last {
            while i + 1 < self.steps.len() && self.steps[i + 1] <= at {
                i += 1;
            }
            if self.steps[i] <= at {
                out.push(running[i]);
            }
            at += every as f64;
        }
        out
    }
}

/// Draws the figure and prints each run's figures.
pub(super) fn run(args: CurvesArgs) -> Result<(), Error> {
    if args.out.exists() {
        return Err(Error::Usage(format!(
            "--out {} exists: give a new file (it is not overwritten)",
            args.out.display()
        )));
    }
    let window = usize::try_from(args.window).unwrap_or(usize::MAX);
    dqn_os::outln!(
        "{:<10} {:<40} {:>9} {:>9} {:>13} {:>13} {:>16}",
        "group",
        "run",
        "episodes",
        "env steps",
        "final mean",
        "best mean",
        "first >= target"
    );
    let mut lines = Vec::new();
    for g in &args.groups {
        let mut curves = Vec::new();
        for dir in &g.dirs {
            let e = Episodes::read(dir)?;
            let running = e.running(window);
            let full = &running[running.len().min(window) - 1..];
            let best = full.iter().copied().fold(f64::MIN, f64::max);
            let first = args.target.and_then(|t| {
                (window - 1..running.len())
                    .find(|&i| running[i] >= t)
                    .map(|i| format!("{:.0}", e.steps[i]))
            });
            dqn_os::outln!(
                "{:<10} {:<40} {:>9} {:>9.0} {:>13.1} {:>13.1} {:>16}",
                g.name,
                dir.display().to_string(),
                e.returns.len(),
                e.steps.last().copied().unwrap_or(0.0),
                running.last().copied().unwrap_or(f64::NAN),
                best,
                first.unwrap_or_else(|| "-".into())
            );
            curves.push(e.curve(window, args.every));
        }
        lines.push(Line {
            label: g.name.clone(),
            band: Band::across(&curves),
        });
    }
    let panel = Panel {
        title: format!(
            "mean return of the latest {} episodes (band: one sd over runs)",
            args.window
        ),
        x_label: format!("env steps / {}", args.every),
        y_label: "return".into(),
        lines,
    };
    line_panels(&args.out, &args.title, &[panel], 1)?;
    dqn_os::outln!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_running_mean_covers_the_latest_episodes_and_the_curve_reads_it_on_a_grid() {
        let e = Episodes {
            steps: vec![10.0, 20.0, 35.0, 50.0],
            returns: vec![1.0, 3.0, 5.0, 7.0],
        };
        assert_eq!(e.running(2), vec![1.0, 2.0, 4.0, 6.0]);
        // At 10, 20, 30, 40, 50: the latest episode ended by then.
        assert_eq!(e.curve(2, 10), vec![1.0, 2.0, 2.0, 4.0, 6.0]);
        assert!(parse_group("uniform=a,b").is_ok_and(|g| g.dirs.len() == 2));
        for bad in ["uniform", "=a", "uniform="] {
            assert!(parse_group(bad).is_err(), "{bad}");
        }
    }
}
