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
        "binary {} not found; run the tests with `cargo test --workspace` so it is built",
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
