//! Spawning actor processes and making sure none outlives the learner.

use crate::config::TrainConfig;
use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The actor binary: `cfg.ipc.actor_bin`, else `actor` next to this executable.
pub fn actor_binary(cfg: &TrainConfig) -> Result<PathBuf, crate::Error> {
    let path = match &cfg.ipc.actor_bin {
        Some(p) => p.clone(),
        None => std::env::current_exe()
            .map_err(|e| crate::Error::Actors(format!("cannot locate this executable: {e}")))?
            .with_file_name("actor"),
    };
    if path.is_file() {
        Ok(path)
    } else {
        Err(crate::Error::Config(format!(
            "actor binary {} not found (build it with `cargo build --release -p actor`, or pass --actor-bin)",
            path.display()
        )))
    }
}

/// One spawned actor process.
#[derive(Debug)]
struct Spawned {
    index: usize,
    generation: u32,
    child: Child,
}

/// An actor process that ended before it was told to stop.
#[derive(Debug, Clone, PartialEq)]
pub struct Exited {
    /// Its slot.
    pub index: usize,
    /// Its incarnation.
    pub generation: u32,
    /// How it ended, e.g. "killed by signal 9".
    pub how: String,
}

/// How a process ended, in words.
fn describe(status: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        (None, None) => format!("ended ({status})"),
    }
}

/// Spawned actors, killed on drop if still running.
#[derive(Debug, Default)]
pub struct Actors {
    children: Vec<Spawned>,
}

impl Actors {
    /// Spawns incarnation `generation` of actor `index` of run `run`, its stderr going to
    /// `log`.
    pub fn spawn(
        &mut self,
        bin: &Path,
        run: &str,
        (index, generation): (usize, u32),
        cfg: &TrainConfig,
        log: &Path,
    ) -> Result<(), crate::Error> {
        let schedule = cfg.ipc.schedule_of(index, cfg.schedule);
        let hidden: Vec<String> = cfg.hidden.iter().map(ToString::to_string).collect();
        let stderr = File::create(log)?;
        let child = Command::new(bin)
            .args(["--run", run, "--index", &index.to_string()])
            .args(["--generation", &generation.to_string()])
            .args([
                "--schedule",
                &schedule.to_string(),
                "--seed",
                &cfg.seed.to_string(),
            ])
            .args([
                "--batch-size",
                &cfg.ipc.actor_batch.to_string(),
                "--hidden",
                &hidden.join(","),
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            // Its own process group: a terminal's Ctrl-C reaches only the learner, which
            // then stops its actors in order.
            .process_group(0)
            .spawn()
            .map_err(|e| crate::Error::Actors(format!("cannot start {}: {e}", bin.display())))?;
        self.children.push(Spawned {
            index,
            generation,
            child,
        });
        Ok(())
    }

    /// Number of spawned actors still running.
    pub fn running(&mut self) -> usize {
        self.children
            .iter_mut()
            .map(|s| usize::from(matches!(s.child.try_wait(), Ok(None))))
            .sum()
    }

    /// The actors that have exited since the last call (while the run goes on, every
    /// exit is a crash), removed from the set.
    pub fn reap(&mut self) -> Vec<Exited> {
        let mut gone = Vec::new();
        self.children.retain_mut(|s| match s.child.try_wait() {
            Ok(None) => true,
            Ok(Some(status)) => {
                gone.push(Exited {
                    index: s.index,
                    generation: s.generation,
                    how: describe(status),
                });
                false
            }
            Err(e) => {
                gone.push(Exited {
                    index: s.index,
                    generation: s.generation,
                    how: format!("lost ({e})"),
                });
                false
            }
        });
        gone
    }

    /// Waits up to `timeout` for every actor to exit, then kills the rest. Returns the
    /// indices of actors that had to be killed or exited with an error.
    pub fn finish(&mut self, timeout: Duration, mut while_waiting: impl FnMut()) -> Vec<String> {
        let start = Instant::now();
        while self.running() > 0 && start.elapsed() < timeout {
            while_waiting();
            std::thread::sleep(Duration::from_millis(2));
        }
        let mut problems = Vec::new();
        for Spawned { index, child, .. } in &mut self.children {
            match child.try_wait() {
                Ok(Some(status)) if status.success() => {}
                Ok(Some(status)) => {
                    problems.push(format!("actor {index} {}", describe(status)));
                }
                _ => {
                    let _ = child.kill();
                    let _ = child.wait();
                    problems.push(format!("actor {index} did not stop and was killed"));
                }
            }
        }
        self.children.clear();
        problems
    }
}

impl Drop for Actors {
    fn drop(&mut self) {
        for s in &mut self.children {
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
    }
}
