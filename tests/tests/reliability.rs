//! What a hostile or unlucky user does to a run, with the real binaries: stalled and
//! duplicate actors, respawns mid-schedule, budgets against the data flow, early signals,
//! divergence, and a run directory that must never be overwritten by accident.

use integration_tests::{
    KillOnDrop, Scratch, actor_of, actors_of, learner, metrics, new_shm_files, serial, shm_files,
    signal, spawn, stderr_of, unique_run_id, wait_exit, wait_for_episodes, wait_for_line,
};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(120);

fn code(out: &std::process::Output) -> Option<i32> {
    out.status.code()
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The `env_step` and `epsilon` columns of the whole rows of `dir/episodes.csv` (a run in
/// progress may have written half a row).
fn epsilons(dir: &str) -> Vec<(u64, f64)> {
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|c| *c == name).expect("column");
    let (step, eps) = (col("env_step"), col("epsilon"));
    lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != header.len() {
                return None;
            }
            Some((f[step].parse().ok()?, f[eps].parse().ok()?))
        })
        .collect()
}

#[test]
fn a_stalled_actor_is_replaced_and_the_time_budget_holds() {
    let _s = serial();
    let tmp = Scratch::new("stall");
    let dir = tmp.join("run");
    let run = unique_run_id("stall");
    let mut child = spawn(
        "learner",
        &[
            "train",
            "--max-seconds",
            "6",
            "--max-env-steps",
            "100000000",
            "--actor-stall-timeout",
            "1",
            "--run-id",
            &run,
            "--out",
            &dir,
        ],
    );
    wait_for_episodes(&mut child, &dir, 5, LONG);
    let victim = actor_of(&run, 0).expect("actor 0 runs");
    signal(victim, libc::SIGSTOP);
    let status = wait_exit(&mut child, LONG);
    let err = stderr_of(&mut child);
    assert!(status.success(), "{err}");
    assert!(err.contains("stalled"), "{err}");
    let m = metrics(&dir);
    assert_eq!(m["stop_reason"], "time_limit");
    let wall = m["wall_seconds"].as_f64().expect("wall");
    eprintln!("a 6 s budget with a stalled actor ended after {wall:.3} s");
    assert!(wall < 7.0, "the time budget did not hold: {wall} s");
    assert!(m["actors_stalled"].as_u64().expect("stalled") >= 1);
    assert!(m["actor_restarts"].as_u64().expect("restarts") >= 1);
    let actors = m["actors"].as_array().expect("actors");
    assert!(
        actors
            .iter()
            .any(|a| a["stalled"] == true && a["index"] == 0)
    );
    let respawn = actors
        .iter()
        .find(|a| a["index"] == 0 && a["stalled"] == false)
        .expect("a respawn of slot 0");
    assert!(respawn["batches_received"].as_u64().expect("received") > 0);
    assert_eq!(m["transitions_dropped"], 0);
    let healthy = std::fs::read_to_string(format!("{dir}/actor-1.log")).expect("log");
    assert!(!healthy.contains("learner gone"), "{healthy}");
    assert!(actors_of(&run).is_empty(), "orphaned actors");
}

#[test]
fn a_taken_slot_is_refused_and_a_dead_actors_slot_can_be_rejoined() {
    let _s = serial();
    let tmp = Scratch::new("claims");
    let dir = tmp.join("run");
    let run = unique_run_id("claims");
    let mut learner_child = spawn(
        "learner",
        &[
            "train",
            "--actors",
            "1",
            "--max-env-steps",
            "100000000",
            "--run-id",
            &run,
            "--out",
            &dir,
        ],
    );
    wait_for_episodes(&mut learner_child, &dir, 5, LONG);
    // A second actor on the spawned actor's slot.
    let mut dup = spawn("actor", &["--run", &run, "--index", "0"]);
    let status = wait_exit(&mut dup, LONG);
    let err = stderr_of(&mut dup);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("slot 0 refused: another live actor owns it"),
        "{err}"
    );
    // One with another batch size.
    let mut other = spawn(
        "actor",
        &["--run", &run, "--index", "1", "--batch-size", "32"],
    );
    let status = wait_exit(&mut other, LONG);
    let err = stderr_of(&mut other);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("batch size is not the run's"), "{err}");
    // One that steps another environment: it reads the run's env from the weights.
    let mut other = spawn(
        "actor",
        &["--run", &run, "--index", "1", "--env", "acrobot"],
    );
    let status = wait_exit(&mut other, LONG);
    let err = stderr_of(&mut other);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("learns CartPole-v1 (--env cartpole)")
            && err.contains("this actor steps Acrobot-v1 (--env acrobot)"),
        "{err}"
    );
    // A hand-joined actor on a spare slot, killed, and another taking its slot.
    let mut first = spawn("actor", &["--run", &run, "--index", "1"]);
    wait_for_line(&mut first, "claimed slot 1", LONG);
    first.0.kill().expect("kill");
    first.0.wait().expect("reap");
    let mut second = spawn("actor", &["--run", &run, "--index", "1"]);
    wait_for_line(&mut second, "claimed slot 1", LONG);
    std::thread::sleep(Duration::from_millis(300));
    signal(learner_child.0.id(), libc::SIGINT);
    assert_eq!(wait_exit(&mut learner_child, LONG).code(), Some(130));
    assert!(wait_exit(&mut second, LONG).success());
    let m = metrics(&dir);
    assert!(m["claims_refused"].as_u64().expect("refused") >= 2);
    assert_eq!(m["batches_unclaimed"], 0);
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    let slot1: Vec<_> = m["actors"]
        .as_array()
        .expect("actors")
        .iter()
        .filter(|a| a["index"] == 1)
        .collect();
    assert_eq!(slot1.len(), 2, "{slot1:?}");
    assert!(slot1[0]["crashed"].as_str().expect("lost").contains("gone"));
    assert_eq!(slot1[1]["finished"], true);
    // No two streams merged into one: every episode is a CartPole episode.
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes");
    for line in text.lines().skip(1) {
        let length: u32 = line
            .split(',')
            .nth(3)
            .expect("length")
            .parse()
            .expect("int");
        assert!(length <= 500, "{line}");
    }
}

#[test]
fn a_respawned_actor_continues_its_slots_schedule() {
    let _s = serial();
    let tmp = Scratch::new("continue");
    let dir = tmp.join("run");
    let run = unique_run_id("continue");
    let mut child = spawn(
        "learner",
        &[
            "train",
            "--max-env-steps",
            "30000",
            "--run-id",
            &run,
            "--out",
            &dir,
        ],
    );
    // linear:4000,end=0.02 over each slot's steps: by 12,000 env steps both are at 0.02.
    wait_for_episodes(&mut child, &dir, 5, LONG);
    let start = Instant::now();
    while epsilons(&dir).last().is_none_or(|(s, _)| *s < 12_000) {
        assert!(
            start.elapsed() < LONG,
            "the run never got to 12,000 env steps"
        );
        assert!(
            matches!(child.0.try_wait(), Ok(None)),
            "learner ended early"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let killed_at = epsilons(&dir).last().expect("rows").0;
    signal(actor_of(&run, 0).expect("actor 0 runs"), libc::SIGKILL);
    let status = wait_exit(&mut child, LONG);
    assert!(status.success(), "{}", stderr_of(&mut child));
    let m = metrics(&dir);
    assert_eq!(m["actor_restarts"], 1);
    let after: Vec<f64> = epsilons(&dir)
        .into_iter()
        .filter(|(s, _)| *s > killed_at)
        .map(|(_, e)| e)
        .collect();
    assert!(!after.is_empty());
    assert!(
        after.iter().all(|e| (*e - 0.02).abs() < 1e-9),
        "the schedule restarted: {after:?}"
    );
}

#[test]
fn transitions_after_the_budget_are_counted_as_discarded() {
    let _s = serial();
    let tmp = Scratch::new("discard");
    let dir = tmp.join("run");
    // All of it is warm-up: each actor keeps two batches in flight until the budget,
    // which 2000 (not a multiple of 64) ends in the middle of a batch.
    let out = learner(&[
        "train",
        "--max-env-steps",
        "2000",
        "--learning-starts",
        "5000",
        "--final-eval-episodes",
        "2",
        "--run-id",
        &unique_run_id("discard"),
        "--out",
        &dir,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let m = metrics(&dir);
    let n = |k: &str| m[k].as_u64().unwrap_or_else(|| panic!("{k}"));
    assert_eq!(n("transitions_stored"), 2000);
    assert!(n("transitions_discarded") > 0);
    assert_eq!(
        n("transitions_received"),
        n("transitions_stored") + n("transitions_rejected") + n("transitions_discarded")
    );
    assert_eq!(
        n("transitions_sent"),
        n("transitions_received") + n("transitions_dropped")
    );
}

/// iceoryx2's node files (what a crashed process leaves behind).
fn node_files() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/tmp/iceoryx2/nodes")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn an_early_signal_stops_a_run_cleanly_in_either_engine() {
    let _s = serial();
    for (engine, delay_ms) in [
        ("ipc", 0),
        ("ipc", 30),
        ("ipc", 120),
        ("sync", 0),
        ("sync", 30),
    ] {
        let (shm_before, nodes_before) = (shm_files(), node_files());
        let tmp = Scratch::new("early");
        let dir = tmp.join("run");
        let run = unique_run_id("early");
        let mut child = spawn(
            "learner",
            &[
                "train",
                "--engine",
                engine,
                "--max-env-steps",
                "100000000",
                "--run-id",
                &run,
                "--out",
                &dir,
            ],
        );
        let pid = child.0.id();
        let start = Instant::now();
        // The handler is in place before the learner does anything a user can see: the
        // signal lands as soon as the run directory appears, or a little later.
        while !std::path::Path::new(&dir).exists() {
            assert!(start.elapsed() < LONG, "the run directory never appeared");
            std::thread::sleep(Duration::from_micros(100));
        }
        std::thread::sleep(Duration::from_millis(delay_ms));
        signal(pid, libc::SIGTERM);
        let status = wait_exit(&mut child, LONG);
        let err = stderr_of(&mut child);
        assert_eq!(status.code(), Some(130), "{engine} +{delay_ms} ms: {err}");
        let m = metrics(&dir);
        assert_eq!(m["stop_reason"], "interrupted", "{engine} +{delay_ms} ms");
        let start = Instant::now();
        while !actors_of(&run).is_empty() {
            assert!(start.elapsed() < Duration::from_secs(10), "orphaned actors");
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(new_shm_files(&shm_before), Vec::<String>::new(), "{engine}");
        let left: Vec<_> = node_files().difference(&nodes_before).cloned().collect();
        assert!(
            left.is_empty(),
            "{engine} +{delay_ms} ms left iceoryx2 nodes {left:?}"
        );
    }
}

#[test]
fn divergence_stops_the_run_and_keeps_the_last_finite_checkpoint() {
    let _s = serial();
    let tmp = Scratch::new("diverge");
    for engine in ["sync", "ipc"] {
        let dir = tmp.join(engine);
        let out = learner(&[
            "train",
            "--engine",
            engine,
            "--learning-rate",
            "1e30",
            "--checkpoint-every",
            "500",
            "--max-env-steps",
            "20000",
            "--run-id",
            &unique_run_id("diverge"),
            "--out",
            &dir,
        ]);
        let err = stderr(&out);
        assert_eq!(code(&out), Some(1), "{engine}: {err}");
        assert!(err.contains("training diverged"), "{engine}: {err}");
        let m = metrics(&dir);
        assert_eq!(m["stop_reason"], "diverged");
        assert!(!m["divergence"].is_null());
        // The checkpoint on disk is a finite one, from before the divergence.
        let ck = learner::engine::checkpoint::load(std::path::Path::new(&dir))
            .unwrap_or_else(|e| panic!("{engine}: {e}"));
        assert!(ck.agent.online.iter().all(|v| v.is_finite()));
        assert!(ck.agent.inserted <= m["env_steps"].as_u64().expect("steps"));
    }
}

#[test]
fn a_run_directory_is_never_overwritten_or_shared_by_accident() {
    let tmp = Scratch::new("overwrite");
    let dir = tmp.join("run");
    let run = |extra: &[&str]| {
        let mut a = vec![
            "train",
            "--engine",
            "sync",
            "--max-env-steps",
            "3000",
            "--checkpoint-every",
            "1000",
            "--final-eval-episodes",
            "2",
            "--out",
            dir.as_str(),
        ];
        a.extend_from_slice(extra);
        learner(&a)
    };
    assert!(run(&[]).status.success());
    let before = std::fs::read(format!("{dir}/metrics.json")).expect("metrics");
    let again = run(&["--seed", "5"]);
    assert_eq!(code(&again), Some(2));
    assert!(
        stderr(&again).contains("already holds a run"),
        "{}",
        stderr(&again)
    );
    assert_eq!(
        std::fs::read(format!("{dir}/metrics.json")).expect("same"),
        before
    );
    assert!(run(&["--overwrite", "--seed", "5"]).status.success());
    let replaced = std::fs::read(format!("{dir}/metrics.json")).expect("metrics");
    assert_ne!(replaced, before);
    // Two resumes of one directory at once: the second is refused while the first runs.
    let episodes = format!("{dir}/episodes.csv");
    let size = |p: &str| std::fs::metadata(p).map_or(0, |m| m.len());
    let size0 = size(&episodes);
    let mut first = spawn(
        "learner",
        &[
            "train",
            "--resume",
            &dir,
            "--max-env-steps",
            "100000000",
            "--max-seconds",
            "60",
        ],
    );
    let start = Instant::now();
    while size(&episodes) <= size0 {
        assert!(start.elapsed() < LONG, "the first resume never ran");
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = learner(&["train", "--resume", &dir, "--max-env-steps", "5000"]);
    assert_eq!(code(&second), Some(2), "{}", stderr(&second));
    assert!(
        stderr(&second).contains("in use by another process"),
        "{}",
        stderr(&second)
    );
    signal(first.0.id(), libc::SIGINT);
    assert_eq!(wait_exit(&mut first, LONG).code(), Some(130));
    let leftovers: Vec<String> = std::fs::read_dir(&dir)
        .expect("dir")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // An --out that is a file, or that cannot be made, is refused with its path.
    let file = tmp.join("a-file");
    std::fs::write(&file, "x").expect("file");
    for bad in [file.as_str(), "/proc/1/run"] {
        let out = learner(&["train", "--engine", "sync", "--out", bad]);
        assert_eq!(code(&out), Some(2), "{bad}: {}", stderr(&out));
        assert!(stderr(&out).contains(bad), "{bad}: {}", stderr(&out));
    }
}

#[test]
fn a_damaged_or_non_finite_checkpoint_is_refused() {
    let tmp = Scratch::new("integrity");
    let dir = tmp.join("run");
    let out = learner(&[
        "train",
        "--engine",
        "sync",
        "--max-env-steps",
        "3000",
        "--checkpoint-every",
        "1500",
        "--final-eval-episodes",
        "2",
        "--out",
        &dir,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let path = format!("{dir}/checkpoint.safetensors");
    let good = std::fs::read(&path).expect("checkpoint");
    let resume = || learner(&["train", "--resume", &dir, "--max-env-steps", "4000"]);
    // One flipped bit in the tensor data.
    let mut flipped = good.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x01;
    std::fs::write(&path, &flipped).expect("write");
    let out = resume();
    assert_eq!(code(&out), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("fails its checksum"),
        "{}",
        stderr(&out)
    );
    // A NaN in Adam's second moments, with its checksum made to match.
    let nan = integration_tests::safetensors::rewrite_tensor(&good, "adam.v", |bytes| {
        bytes[..4].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    std::fs::write(&path, &nan).expect("write");
    let out = resume();
    assert_eq!(code(&out), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("non-finite"), "{}", stderr(&out));
    std::fs::write(&path, &good).expect("write");
    assert!(resume().status.success());
}

#[test]
fn qlearn_stops_on_a_signal_with_whole_rows_and_its_metrics() {
    let tmp = Scratch::new("qlearn-int");
    let dir = tmp.join("run");
    let mut child = spawn(
        "learner",
        &["qlearn", "--episodes", "1000000000", "--out", &dir],
    );
    let start = Instant::now();
    while std::fs::read_to_string(format!("{dir}/episodes.csv")).map_or(0, |t| t.len()) < 10_000 {
        assert!(start.elapsed() < LONG, "no episodes");
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(child.0.id(), libc::SIGINT);
    assert_eq!(wait_exit(&mut child, LONG).code(), Some(130));
    let m = metrics(&dir);
    assert_eq!(m["stop_reason"], "interrupted");
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("csv");
    let rows: Vec<&str> = text.lines().skip(1).collect();
    assert_eq!(rows.len() as u64, m["episodes"].as_u64().expect("episodes"));
    assert!(rows.iter().all(|r| r.split(',').count() == 4));
    assert!(text.ends_with('\n'));
}

#[test]
fn a_fourth_actor_joined_by_hand_is_told_how_many_slots_exist() {
    let _s = serial();
    let tmp = Scratch::new("full");
    let dir = tmp.join("run");
    let run = unique_run_id("full");
    let mut learner_child = spawn(
        "learner",
        &[
            "train",
            "--actors",
            "1",
            "--max-env-steps",
            "100000000",
            "--run-id",
            &run,
            "--out",
            &dir,
        ],
    );
    wait_for_episodes(&mut learner_child, &dir, 5, LONG);
    let mut joined: Vec<KillOnDrop> = Vec::new();
    for index in ["1", "2"] {
        let mut a = spawn("actor", &["--run", &run, "--index", index]);
        wait_for_line(&mut a, "claimed slot", LONG);
        joined.push(a);
    }
    let mut fourth = spawn("actor", &["--run", &run, "--index", "3"]);
    let status = wait_exit(&mut fourth, LONG);
    let err = stderr_of(&mut fourth);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("has 3 actor slots, 0 to 2"), "{err}");
    signal(learner_child.0.id(), libc::SIGINT);
    assert_eq!(wait_exit(&mut learner_child, LONG).code(), Some(130));
    for mut a in joined {
        assert!(wait_exit(&mut a, LONG).success());
    }
}
