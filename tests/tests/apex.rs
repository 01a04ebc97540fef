//! Ape-X's parts end to end: a dueling head over real actors, a head mismatch the
//! parameter count cannot see, and initial priorities scored where the steps are made
//! (the sync engine's stepper, the actor processes), read back from the checkpoint's
//! replay against the Q-network that scored them.

use dqn_nn::{Activations, QNetwork, qnet::argmax};
use integration_tests::{Scratch, metrics, ok, spawn, stderr_of, u, unique_run_id, wait_exit};
use learner::engine::checkpoint;
use std::path::Path;
use std::time::Duration;

const LONG: Duration = Duration::from_secs(180);

/// A run of `steps` env steps in `dir` that never trains (learning starts after its
/// budget), so the network that scored every stored step is the initial one the
/// checkpoint holds; `flags` pick the engine, head and priorities.
fn untrained(dir: &str, steps: &str, flags: &[&str]) {
    let mut args = vec![
        "train",
        "--replay",
        "per",
        "--max-env-steps",
        steps,
        "--learning-starts",
        "1000000",
        "--checkpoint-every",
        steps,
        "--eval-every",
        "1000000",
        "--final-eval-episodes",
        "1",
        "--no-tensorboard",
        "--out",
        dir,
    ];
    args.extend(flags);
    ok(&integration_tests::learner(&args));
}

/// Checks every stored slot's leaf (`p^alpha`, alpha 0.6) against the priority its step
/// scores under the checkpoint's online network: `min(|TD| + 1e-6, 1)` with gamma 0.99
/// (1 is the largest priority before any update). Returns the share of slots below it:
/// an untrained CartPole network's |TD| is near the reward, 1, so most steps start at the
/// cap; the leaves that match their scores one by one are what the tests check.
fn check_scored_leaves(dir: &str) -> f64 {
    let ck = checkpoint::load(Path::new(dir)).expect("checkpoint");
    assert_eq!(ck.agent.updates, 0, "the run must not have trained");
    let net = QNetwork::from_params(
        ck.config.hyper.net_shape().expect("shape"),
        ck.agent.online.clone(),
    )
    .expect("online network");
    let replay = ck.agent.replay.expect("the checkpoint holds its replay");
    assert_eq!(replay.max_priority, 1.0);
    let d = net.shape().input();
    let mut acts = Activations::new(net.shape(), 1);
    let mut below = 0;
    for (i, (t, &leaf)) in replay
        .transitions
        .iter()
        .zip(&replay.priorities)
        .enumerate()
    {
        let q_taken = net.q_values(&t.obs()[..d], &mut acts)[t.action() as usize];
        let bootstrap = if t.terminated() == 1 {
            0.0
        } else {
            let next = net.q_values(&t.next_obs()[..d], &mut acts);
            0.99 * next[argmax(next) as usize]
        };
        let raw = (f64::from((q_taken - (t.reward() + bootstrap)).abs()) + 1e-6).min(1.0);
        let want = raw.powf(0.6);
        assert!(
            (leaf - want).abs() <= 1e-5 * (1.0 + want),
            "slot {i}: leaf {leaf}, its step scores {want}"
        );
        below += usize::from(raw < 1.0);
    }
    below as f64 / replay.transitions.len() as f64
}

#[test]
fn the_sync_engine_starts_each_transition_at_its_scored_priority_with_either_head() {
    let tmp = Scratch::new("apex-sync");
    for head in [&[][..], &["--dueling"]] {
        let dir = tmp.join(&format!("scored{}", head.len()));
        let mut flags = vec!["--engine", "sync", "--initial-priority", "actor"];
        flags.extend(head);
        untrained(&dir, "600", &flags);
        let below = check_scored_leaves(&dir);
        assert!(
            below > 0.05,
            "{head:?}: only {below} of the slots start below the max"
        );
    }
    let dir = tmp.join("max");
    untrained(&dir, "600", &["--engine", "sync"]);
    let ck = checkpoint::load(Path::new(&dir)).expect("checkpoint");
    let replay = ck.agent.replay.expect("replay");
    assert!(
        replay.priorities.iter().all(|&p| p == 1.0),
        "--initial-priority max starts every transition at the largest"
    );
}

#[test]
fn dueling_actors_score_their_steps_in_lanes_and_the_learner_stores_those_scores() {
    let tmp = Scratch::new("apex-ipc");
    let dir = tmp.join("run");
    untrained(
        &dir,
        "800",
        &[
            "--engine",
            "ipc",
            "--actors",
            "2",
            "--envs-per-actor",
            "2",
            "--actor-batch",
            "8",
            "--dueling",
            "--initial-priority",
            "actor",
        ],
    );
    let below = check_scored_leaves(&dir);
    assert!(
        below > 0.05,
        "only {below} of the slots start below the max"
    );
    let m = metrics(&dir);
    assert_eq!(u(&m["transitions_sent"]), u(&m["transitions_received"]));
    assert_eq!(u(&m["transitions_rejected"]), 0);
}

#[test]
fn an_actor_with_another_head_is_refused_even_with_the_runs_parameter_count() {
    // CartPole 4x7x2 and 4x6x(1+2) dueling both have 51 parameters: only the claim's head
    // tells them apart.
    let tmp = Scratch::new("apex-head");
    let dir = tmp.join("run");
    let run = unique_run_id("head");
    let mut l = spawn(
        "learner",
        &[
            "train",
            "--actors",
            "0",
            "--hidden",
            "7",
            "--max-env-steps",
            "1000",
            "--no-tensorboard",
            "--run-id",
            &run,
            "--out",
            &dir,
        ],
    );
    let actor = |extra: &[&str]| {
        let mut args = vec!["--run", &run, "--index", "0", "--connect-timeout", "60"];
        args.extend(extra);
        std::process::Command::new(integration_tests::bin("actor"))
            .args(&args)
            .output()
            .expect("actor starts")
    };
    let out = actor(&["--hidden", "6", "--dueling"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("--dueling"), "{err}");
    let out = actor(&["--hidden", "7"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let status = wait_exit(&mut l, LONG);
    assert!(status.success(), "{}", stderr_of(&mut l));
    let m = metrics(&dir);
    assert_eq!(u(&m["env_steps"]), 1000);
    assert_eq!(u(&m["claims_refused"]), 1);
}
