//! Checkpoints and `learner train --resume`, with the real binaries.

use integration_tests::{Scratch, episodes_without_wall, learner, metrics, ok, signal};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The tensor bytes of a safetensors file (everything after its JSON header), which hold
/// the networks, the optimiser and the replay buffer.
fn tensor_bytes(dir: &str) -> Vec<u8> {
    let bytes = std::fs::read(format!("{dir}/checkpoint.safetensors")).expect("checkpoint");
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[..8]);
    let n = u64::from_le_bytes(len) as usize;
    bytes[8 + n..].to_vec()
}

fn sync_args<'a>(replay: &'a str, dir: &'a str) -> Vec<&'a str> {
    vec![
        "train",
        "--engine",
        "sync",
        "--replay",
        replay,
        "--seed",
        "3",
        "--max-env-steps",
        "9000",
        "--learning-starts",
        "500",
        "--eval-every",
        "1500",
        "--eval-episodes",
        "3",
        "--final-eval-episodes",
        "3",
        "--checkpoint-every",
        "1500",
        "--out",
        dir,
    ]
}

#[test]
fn a_stopped_sync_run_resumes_bit_identically() {
    let tmp = Scratch::new("resume");
    // The last case stops with steps in its n-step window, which the checkpoint keeps.
    for (replay, n_step) in [("uniform", "1"), ("per", "1"), ("none", "1"), ("per", "3")] {
        let (a, b) = (
            tmp.join(&format!("{replay}-{n_step}-a")),
            tmp.join(&format!("{replay}-{n_step}-b")),
        );
        let mut whole = sync_args(replay, &a);
        whole.extend(["--n-step", n_step]);
        ok(&learner(&whole));
        // B stops early at its time budget (with a checkpoint), then resumes to the end.
        let mut stopped = sync_args(replay, &b);
        stopped.extend(["--n-step", n_step, "--max-seconds", "0.000001"]);
        ok(&learner(&stopped));
        if n_step != "1" {
            let ckpt = std::fs::read(format!("{b}/checkpoint.safetensors")).expect("checkpoint");
            assert!(
                String::from_utf8_lossy(&ckpt).contains("pending"),
                "the stop left no steps in the window: the case tests nothing"
            );
        }
        let partial = episodes_without_wall(&b).len();
        assert!(
            partial < episodes_without_wall(&a).len(),
            "{replay} n={n_step}: did not stop early"
        );
        let resumed = learner(&["train", "--resume", &b, "--max-seconds", "100000"]);
        ok(&resumed);
        assert_eq!(
            episodes_without_wall(&a),
            episodes_without_wall(&b),
            "{replay} n={n_step}: episodes differ"
        );
        assert!(
            tensor_bytes(&a) == tensor_bytes(&b),
            "{replay} n={n_step}: final networks, optimiser or replay differ"
        );
    }
}

#[test]
fn a_run_resumed_after_its_first_solve_keeps_the_solved_learning_rate() {
    let tmp = Scratch::new("resume-solved");
    let (a, b) = (tmp.join("a"), tmp.join("b"));
    let run = |dir: &str, steps: &str| {
        let mut args = sync_args("uniform", dir);
        let at = args.iter().position(|x| *x == "9000").expect("budget");
        args[at] = steps;
        args.extend(["--solved-lr-scale", "0.1"]);
        learner(&args)
    };
    ok(&run(&a, "36000"));
    // B stops at its budget (with a checkpoint) after solving, then goes on to A's budget.
    ok(&run(&b, "27000"));
    let m = metrics(&b);
    assert!(
        m["env_steps_to_solve"].as_u64().is_some_and(|s| s < 27_000),
        "the first part must solve for this test to mean anything: {m}"
    );
    ok(&learner(&[
        "train",
        "--resume",
        &b,
        "--max-env-steps",
        "36000",
    ]));
    assert_eq!(episodes_without_wall(&a), episodes_without_wall(&b));
    assert!(
        tensor_bytes(&a) == tensor_bytes(&b),
        "the resumed run trained with another learning rate"
    );
}

#[test]
fn a_killed_sync_run_resumes_from_its_last_checkpoint_bit_identically() {
    let tmp = Scratch::new("resume-kill");
    let (a, b) = (tmp.join("a"), tmp.join("b"));
    let long = |dir: &str| {
        let mut args = sync_args("per", dir);
        let at = args.iter().position(|x| *x == "9000").expect("budget");
        args[at] = "60000";
        args.iter().map(ToString::to_string).collect::<Vec<_>>()
    };
    ok(&learner(
        &long(&a).iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    let mut child = Command::new(integration_tests::bin("learner"))
        .args(long(&b))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("learner starts");
    let ckpt = format!("{b}/checkpoint.safetensors");
    let start = Instant::now();
    while !std::path::Path::new(&ckpt).exists() {
        assert!(start.elapsed() < Duration::from_secs(60), "no checkpoint");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().expect("SIGKILL");
    let status = child.wait().expect("reap");
    assert!(!status.success(), "the run finished before it was killed");
    ok(&learner(&["train", "--resume", &b]));
    assert_eq!(episodes_without_wall(&a), episodes_without_wall(&b));
    assert!(tensor_bytes(&a) == tensor_bytes(&b));
}

#[test]
fn sigterm_on_a_sync_run_writes_a_checkpoint_that_resumes() {
    let tmp = Scratch::new("resume-term");
    let dir = tmp.join("run");
    let mut child = Command::new(integration_tests::bin("learner"))
        .args([
            "train",
            "--engine",
            "sync",
            "--max-env-steps",
            "100000000",
            "--out",
            &dir,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("learner starts");
    let episodes = format!("{dir}/episodes.csv");
    let start = Instant::now();
    while std::fs::metadata(&episodes).map(|m| m.len()).unwrap_or(0) < 2000 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "run never got going"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    signal(child.id(), libc::SIGTERM);
    let status = child.wait().expect("reap");
    assert_eq!(status.code(), Some(130));
    let m = metrics(&dir);
    assert_eq!(m["stop_reason"], "interrupted");
    let stopped_at = m["env_steps"].as_u64().expect("steps");
    let resumed = learner(&[
        "train",
        "--resume",
        &dir,
        "--max-env-steps",
        &(stopped_at + 1000).to_string(),
    ]);
    ok(&resumed);
    let m = metrics(&dir);
    assert_eq!(m["env_steps"].as_u64(), Some(stopped_at + 1000));
    assert_eq!(m["stop_reason"], "budget");
}

#[test]
fn an_ipc_run_resumes_with_new_actors() {
    let tmp = Scratch::new("resume-ipc");
    let dir = tmp.join("run");
    let first = learner(&[
        "train",
        "--engine",
        "ipc",
        "--max-env-steps",
        "6000",
        "--learning-starts",
        "500",
        "--checkpoint-every",
        "3000",
        "--final-eval-episodes",
        "2",
        "--out",
        &dir,
    ]);
    ok(&first);
    let before = episodes_without_wall(&dir).len();
    ok(&learner(&[
        "train",
        "--resume",
        &dir,
        "--max-env-steps",
        "12000",
    ]));
    let m = metrics(&dir);
    assert_eq!(m["env_steps"], 12000);
    assert_eq!(m["transitions_dropped"], 0);
    let rows = episodes_without_wall(&dir);
    assert!(rows.len() > before);
    // Episode numbers run on from the checkpoint without a gap or a repeat.
    for (i, row) in rows.iter().skip(1).enumerate() {
        assert!(row.starts_with(&format!("{i},")), "row {i}: {row}");
    }
    // The metrics count the whole run: the first process's two actors and the resumed
    // process's two, which are new incarnations (new generations, new random streams)
    // that continue their slots' env steps.
    let actors = m["actors"].as_array().expect("actors");
    assert_eq!(actors.len(), 4, "{actors:?}");
    let mut generations: Vec<u64> = actors
        .iter()
        .map(|a| a["generation"].as_u64().expect("generation"))
        .collect();
    generations.sort_unstable();
    generations.dedup();
    assert_eq!(
        generations.len(),
        4,
        "every incarnation has its own generation"
    );
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    for slot in [0, 1] {
        let steps: Vec<u64> = actors
            .iter()
            .filter(|a| a["index"] == slot)
            .map(|a| a["env_steps"].as_u64().expect("env steps"))
            .collect();
        assert_eq!(steps.len(), 2);
        assert!(steps[1] > steps[0], "slot {slot} counts on: {steps:?}");
    }
}

#[test]
fn bad_resume_input_is_a_usage_error() {
    let tmp = Scratch::new("resume-bad");
    let dir = tmp.join("run");
    ok(&learner(&sync_args("uniform", &dir)));
    let ckpt = format!("{dir}/checkpoint.safetensors");
    let run = |args: &[&str], needle: &str| {
        let out = learner(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    };
    run(
        &["train", "--resume", &tmp.join("missing")],
        "cannot read checkpoint",
    );
    run(
        &["train", "--resume", &dir, "--hidden", "128"],
        "--hidden cannot be changed when resuming",
    );
    run(
        &["train", "--resume", &dir, "--out", &tmp.join("x")],
        "cannot be used with",
    );
    // A different network shape in the metadata than in the tensors (checksums kept
    // valid, so the shape check itself is reached).
    let good = std::fs::read(&ckpt).expect("read");
    let shape = integration_tests::safetensors::rewrite_state(&good, |state| {
        assert!(
            state.contains(r#""hidden":[128,128]"#),
            "hidden in the metadata"
        );
        state.replace(r#""hidden":[128,128]"#, r#""hidden":[128,129]"#)
    });
    std::fs::write(&ckpt, &shape).expect("write");
    run(&["train", "--resume", &dir], "incompatible checkpoint");
    // A damaged file.
    std::fs::write(&ckpt, &good[..good.len() / 2]).expect("write");
    run(&["train", "--resume", &dir], "not a usable checkpoint");
    std::fs::write(&ckpt, b"not a checkpoint at all").expect("write");
    run(&["train", "--resume", &dir], "not a usable checkpoint");
}
