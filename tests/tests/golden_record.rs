//! The Gymnasium golden files (`tests/data/*_golden.csv`, replayed bit for bit by
//! `common/env/tests/golden.rs`) are what Gymnasium records: the script that made them
//! runs again in the test venv.

use integration_tests::{ok, python, repo};
use std::process::Command;

/// The committed files are what Gymnasium 1.4.0 records today, byte for byte: the script
/// that made them is run again (in the test venv, which pins Gymnasium and numpy).
#[test]
fn the_files_are_what_gymnasium_records() {
    let out = Command::new(python("DQN_PY_ACTOR_PYTHON"))
        .arg(repo().join("tests/data/record_golden.py"))
        .arg("--check")
        .output()
        .expect("python starts");
    ok(&out);
}
