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

/// Spawned actors, killed on drop if still running.
#[derive(Debug, Default)]
pub struct Actors {
    children: Vec<(usize, Child)>,
}

impl Actors {
    /// Spawns actor `index` of run `run`, its stderr going to `log`.
    pub fn spawn(
        &mut self,
        bin: &Path,
        run: &str,
        index: usize,
        cfg: &TrainConfig,
        log: &Path,
    ) -> Result<(), crate::Error> {
        let schedule = cfg.ipc.schedule_of(index, cfg.schedule);
        let hidden: Vec<String> = cfg.hidden.iter().map(ToString::to_string).collect();
        let stderr = File::create(log)?;
        let child = Command::new(bin)
            .args(["--run", run, "--index", &index.to_string()])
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
        self.children.push((index, child));
        Ok(())
    }

    /// Number of spawned actors still running.
    pub fn running(&mut self) -> usize {
        self.children
            .iter_mut()
            .map(|(_, c)| usize::from(matches!(c.try_wait(), Ok(None))))
            .sum()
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
        for (index, child) in &mut self.children {
            match child.try_wait() {
                Ok(Some(status)) if status.success() => {}
                Ok(Some(status)) => problems.push(format!("actor {index} exited with {status}")),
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
        for (_, child) in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
