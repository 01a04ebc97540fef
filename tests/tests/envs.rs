//! Acrobot-v1 and MountainCar-v0 end to end, with the real binaries: both engines train
//! on them, a stopped run resumes bit for bit (its replay's observations are the env's
//! width), and the env is fixed for a run's life.

use integration_tests::{Scratch, episodes_without_wall, learner, metrics, ok, unique_run_id};

/// Returns and lengths of `dir/episodes.csv`.
fn episodes(dir: &str) -> Vec<(f64, u32)> {
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes.csv");
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[2].parse().expect("return"), f[3].parse().expect("length"))
        })
        .collect()
}

/// Every episode of an env whose reward is -1 per step (Acrobot's last step gives 0):
/// its return is minus its length, or one more when it terminated.
fn check_episodes(dir: &str, limit: u32) {
    let eps = episodes(dir);
    assert!(!eps.is_empty(), "{dir}: no episodes");
    for (ret, len) in eps {
        assert!(len >= 1 && len <= limit, "{dir}: length {len}");
        let steps = f64::from(len);
        assert!(
            ret == -steps || ret == -steps + 1.0,
            "{dir}: return {ret} over {len} steps"
        );
    }
}

fn sync_args<'a>(env: &'a str, dir: &'a str) -> Vec<&'a str> {
    vec![
        "train",
        "--env",
        env,
        "--engine",
        "sync",
        "--seed",
        "5",
        "--max-env-steps",
        "6000",
        "--learning-starts",
        "500",
        "--eval-every",
        "2000",
        "--eval-episodes",
        "2",
        "--final-eval-episodes",
        "2",
        "--checkpoint-every",
        "2000",
        "--out",
        dir,
    ]
}

#[test]
fn acrobot_and_mountaincar_train_and_resume_bit_for_bit() {
    let tmp = Scratch::new("envs-sync");
    for (env, gym, limit) in [
        ("acrobot", "Acrobot-v1", 500),
        ("mountaincar", "MountainCar-v0", 200),
    ] {
        let (a, b) = (tmp.join(&format!("{env}-a")), tmp.join(&format!("{env}-b")));
        let out = learner(&sync_args(env, &a));
        ok(&out);
        assert!(
            String::from_utf8_lossy(&out.stdout).contains(&format!("DQN on {gym}")),
            "{}",
            String::from_utf8_lossy(&out.stdout)
        );
        let config = std::fs::read_to_string(format!("{a}/config.json")).expect("config");
        assert!(config.contains(&format!("\"env\": \"{env}\"")), "{config}");
        check_episodes(&a, limit);
        let m = metrics(&a);
        assert_eq!(m["env_steps"], 6000);
        // B stops at once (with a checkpoint), then resumes to A's end.
        let mut stopped = sync_args(env, &b);
        stopped.extend(["--max-seconds", "0.000001"]);
        ok(&learner(&stopped));
        ok(&learner(&[
            "train",
            "--resume",
            &b,
            "--max-seconds",
            "100000",
        ]));
        assert_eq!(
            episodes_without_wall(&a),
            episodes_without_wall(&b),
            "{env}: the resumed run differs"
        );
        // The env belongs to the run: a resume cannot change it.
        let changed = learner(&["train", "--resume", &b, "--env", "cartpole"]);
        assert_eq!(changed.status.code(), Some(2));
    }
    let bad = learner(&["train", "--env", "pendulum"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&bad.stderr)
            .contains("expected cartpole, acrobot, mountaincar, external or synthetic:D")
    );
}

#[test]
fn an_ipc_run_on_acrobot_stores_everything_its_actors_send() {
    let tmp = Scratch::new("envs-ipc");
    let dir = tmp.join("run");
    let run = unique_run_id("acrobot");
    let out = learner(&[
        "train",
        "--env",
        "acrobot",
        "--engine",
        "ipc",
        "--actors",
        "2",
        "--max-env-steps",
        "8000",
        "--eval-every",
        "4000",
        "--eval-episodes",
        "2",
        "--final-eval-episodes",
        "2",
        "--run-id",
        &run,
        "--out",
        &dir,
    ]);
    ok(&out);
    check_episodes(&dir, 500);
    let m = metrics(&dir);
    assert_eq!(m["transitions_sent"], m["transitions_received"], "{m}");
    assert_eq!(m["transitions_dropped"], 0, "{m}");
    assert_eq!(m["transitions_rejected"], 0, "{m}");
}

#[test]
fn an_external_env_needs_its_sizes_the_ipc_engine_and_no_spawned_actors() {
    let tmp = Scratch::new("external-usage");
    let out_dir = tmp.join("run");
    let ext = ["--env", "external", "--obs-dim", "6", "--actions", "3"];
    let with =
        |more: &[&'static str]| -> Vec<&'static str> { ext.iter().chain(more).copied().collect() };
    let syn = |more: &[&'static str]| -> Vec<&'static str> {
        ["--env", "synthetic:8"]
            .iter()
            .chain(more)
            .copied()
            .collect()
    };
    for (args, says) in [
        (
            vec!["--env", "external"],
            "needs --obs-dim D and --actions A",
        ),
        (
            vec!["--obs-dim", "4", "--actions", "2"],
            "are for --env external",
        ),
        (
            vec!["--env", "external", "--obs-dim", "4097", "--actions", "3"],
            "1 to 4096 observation values",
        ),
        (
            vec!["--env", "external", "--obs-dim", "0", "--actions", "3"],
            "1 to 4096 observation values",
        ),
        (
            vec![
                "--env",
                "external",
                "--obs-dim",
                "4294967295",
                "--actions",
                "3",
            ],
            "1 to 4096 observation values",
        ),
        (
            vec!["--env", "external", "--obs-dim", "6", "--actions", "1"],
            "2 to 256 actions",
        ),
        (with(&["--engine", "sync"]), "use the ipc engine"),
        (with(&["--actors", "1"]), "give 0"),
        (with(&["--until-solved"]), "no return counts as solved"),
        // A synthetic env is stepped by the run's Rust actors: the ipc engine, a width
        // that fits, no stop on solving.
        (
            vec!["--env", "synthetic:0"],
            "synthetic:D (D observation values, 1 to 4096)",
        ),
        (
            vec!["--env", "synthetic:4097"],
            "synthetic:D (D observation values, 1 to 4096)",
        ),
        (syn(&["--obs-dim", "8"]), "are for --env external"),
        (syn(&["--engine", "sync"]), "use the ipc engine"),
        (syn(&["--until-solved"]), "no return counts as solved"),
    ] {
        let mut all = vec!["train", "--out", &out_dir];
        all.extend(&args);
        let out = learner(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!tmp.path().join("run").exists(), "{args:?} made a run");
    }
    // The study commands step their envs themselves; the bench's actors step built-in
    // and synthetic envs, not external ones.
    for (cmd, env, says) in [
        (
            vec!["sweep", "--out", &out_dir],
            "external",
            "steps its envs itself",
        ),
        (
            vec!["sweep", "--out", &out_dir],
            "synthetic:8",
            "steps its envs itself",
        ),
        (
            vec!["compare-replay", "--out", &out_dir],
            "external",
            "steps its envs itself",
        ),
        (
            vec!["compare-replay", "--out", &out_dir],
            "synthetic:8",
            "steps its envs itself",
        ),
        (
            vec!["bench", "pipeline"],
            "external",
            "the bench's actors step",
        ),
    ] {
        let mut all = cmd.clone();
        all.extend(["--env", env]);
        let out = learner(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd:?} {env}: {err}");
        assert!(err.contains(says), "{cmd:?} {env}: {err}");
    }
    // The Rust actor cannot step an external env: a usage error before it connects.
    let out = std::process::Command::new(integration_tests::bin("actor"))
        .args(["--run", "r", "--index", "0", "--env", "external"])
        .output()
        .expect("actor starts");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("bring their own env"), "{err}");
}
