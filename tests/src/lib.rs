//! Helpers for the integration tests in `tests/`: finding the workspace's binaries and
//! scratch directories that clean up after themselves.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Path of the workspace binary `name`, built by the same `cargo test` run (it sits next
/// to the test executable's `deps/` directory). `DQN_BIN_DIR` overrides the directory.
pub fn bin(name: &str) -> PathBuf {
    let dir = match std::env::var_os("DQN_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => {
            let exe = std::env::current_exe().expect("test executable path");
            exe.parent()
                .and_then(Path::parent)
                .expect("test executable lives in target/<profile>/deps")
                .to_path_buf()
        }
    };
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "binary {} not found; `cargo test --workspace` builds it (through the integration tests of its own package)",
        path.display()
    );
    path
}

/// Runs `learner` with `args` and returns its output.
pub fn learner(args: &[&str]) -> Output {
    Command::new(bin("learner"))
        .args(args)
        .output()
        .expect("learner binary starts")
}

/// The rows of `dir/episodes.csv` without the wall-clock column: what must be identical
/// between two runs of the same seed.
pub fn episodes_without_wall(dir: &str) -> Vec<String> {
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let wall = header
        .iter()
        .position(|c| *c == "wall_seconds")
        .expect("wall_seconds column");
    text.lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(wall);
            f.join(",")
        })
        .collect()
}

/// `dir/metrics.json`, parsed.
pub fn metrics(dir: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(format!("{dir}/metrics.json")).expect("metrics.json");
    serde_json::from_str(&text).expect("metrics.json is valid JSON")
}

/// A child process killed (with its process group) if the test ends before it does.
#[derive(Debug)]
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Sends SIGINT to `pid`, as Ctrl-C in a terminal would.
pub fn interrupt(pid: u32) {
    signal(pid, libc::SIGINT);
}

/// Sends signal `sig` to `pid`.
pub fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) with a pid we spawned and a valid signal number.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

/// Files in /dev/shm now that were not in `before`: what a run left behind.
pub fn new_shm_files(before: &std::collections::BTreeSet<String>) -> Vec<String> {
    shm_files().difference(before).cloned().collect()
}

/// Names of the files in /dev/shm (where iceoryx2 keeps its shared memory).
pub fn shm_files() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// Actor processes of run `run` (command line containing `--run <run>`).
pub fn actors_of(run: &str) -> Vec<u32> {
    let needle = format!("--run\0{run}\0");
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()))
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains(&needle))
                .unwrap_or(false)
        })
        .filter(|pid| *pid != std::process::id())
        .collect()
}

/// The actor process of run `run` in slot `index`, if one is running.
pub fn actor_of(run: &str, index: u32) -> Option<u32> {
    let needle = format!("--index\0{index}\0");
    actors_of(run).into_iter().find(|pid| {
        std::fs::read(format!("/proc/{pid}/cmdline"))
            .map(|c| String::from_utf8_lossy(&c).contains(&needle))
            .unwrap_or(false)
    })
}

/// A run id unique to this test process and call.
pub fn unique_run_id(tag: &str) -> String {
    static COUNTER: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    format!("t-{tag}-{}-{n}", std::process::id())
}

/// A fresh directory under the system temp dir, removed on drop.
#[derive(Debug)]
pub struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// A new empty directory whose name starts with `tag`.
    pub fn new(tag: &str) -> Self {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let path = std::env::temp_dir().join(format!("dqn-{tag}-{}-{stamp}", std::process::id()));
        std::fs::create_dir_all(&path).expect("create scratch dir");
        Self { path }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A path inside the directory, as a string for command lines.
    pub fn join(&self, name: &str) -> String {
        self.path.join(name).to_string_lossy().into_owned()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}
