//! The `actor` binary's command line. (This test also makes `cargo test --workspace` build
//! the binary, which the integration tests in `tests/` start.)

use std::process::Command;

fn actor(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_actor"))
        .args(args)
        .output()
        .expect("actor binary starts")
}

#[test]
fn an_actor_without_a_learner_says_so() {
    let run = format!("nobody-{}", std::process::id());
    let out = actor(&["--run", &run, "--index", "0", "--connect-timeout", "0.3"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("no learner for run '{run}'")),
        "{stderr}"
    );
}

#[test]
fn bad_flags_exit_2() {
    for args in [
        vec!["--run", "bad id!", "--index", "0"],
        vec!["--run", "ok", "--index", "256"],
        vec!["--run", "ok", "--index", "0", "--batch-size", "0"],
        vec!["--run", "ok", "--index", "0", "--schedule", "nope"],
        vec!["--run", "ok", "--index", "0", "--connect-timeout", "-1"],
        vec!["--index", "0"],
    ] {
        let out = actor(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}
