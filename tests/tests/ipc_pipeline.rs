//! The multi-process engine with real `learner` and `actor` processes over iceoryx2.

use integration_tests::{
    KillOnDrop, Scratch, actors_of, bin, interrupt, learner, new_shm_files, shm_files,
    unique_run_id,
};
use serde_json::Value;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Tests here check /dev/shm before and after, so they must not overlap.
static SERIAL: Mutex<()> = Mutex::new(());

fn metrics(dir: &str) -> Value {
    let text = std::fs::read_to_string(format!("{dir}/metrics.json")).expect("metrics.json");
    serde_json::from_str(&text).expect("valid JSON")
}

/// Starts a learner with 2 actors and an endless budget, and waits until it is training
/// (episodes are being recorded).
fn start_endless_run(run: &str, dir: &str) -> KillOnDrop {
    let child = Command::new(bin("learner"))
        .args([
            "train",
            "--engine",
            "ipc",
            "--actors",
            "2",
            "--max-env-steps",
            "100000000",
        ])
        .args(["--run-id", run, "--out", dir])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("learner starts");
    let mut child = KillOnDrop(child);
    let start = Instant::now();
    let episodes = format!("{dir}/episodes.csv");
    while std::fs::read_to_string(&episodes)
        .map(|t| t.lines().count())
        .unwrap_or(0)
        < 5
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "learner never got going"
        );
        assert!(
            matches!(child.0.try_wait(), Ok(None)),
            "learner exited early"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(actors_of(run).len(), 2, "two actors should be running");
    child
}

#[test]
fn two_actors_train_losslessly_and_leave_nothing_behind() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let shm_before = shm_files();
    let tmp = Scratch::new("ipc-two");
    let dir = tmp.join("run");
    let run = unique_run_id("two");
    let out = learner(&[
        "train",
        "--engine",
        "ipc",
        "--actors",
        "2",
        "--max-env-steps",
        "6000",
        "--learning-starts",
        "500",
        "--eval-every",
        "2000",
        "--eval-episodes",
        "3",
        "--final-eval-episodes",
        "5",
        "--run-id",
        &run,
        "--out",
        &dir,
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "learner failed: {stderr}");
    let m = metrics(&dir);
    for key in [
        "transitions_sent",
        "transitions_received",
        "transitions_dropped",
        "actors",
        "env_steps_per_second",
        "batch_transit_us",
        "weight_staleness_us",
        "policy_lag",
        "solved",
        "updates",
        "train_step",
        "replay_sample",
        "stop_reason",
    ] {
        assert!(m.get(key).is_some(), "metrics.json lacks {key}");
    }
    for hist in ["batch_transit_us", "weight_staleness_us", "policy_lag"] {
        for p in ["p50", "p90", "p99", "p999", "max"] {
            assert!(m[hist][p].as_f64().is_some(), "{hist}.{p}");
        }
        assert!(
            m[hist]["count"].as_u64().expect("count") > 0,
            "{hist} recorded nothing"
        );
    }
    assert_eq!(m["env_steps"], 6000);
    assert_eq!(m["stop_reason"], "budget");
    assert_eq!(m["transitions_dropped"], 0, "lossless mode dropped data");
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    let actors = m["actors"].as_array().expect("actors");
    assert_eq!(actors.len(), 2);
    for a in actors {
        let n = |k: &str| a[k].as_u64().unwrap_or_else(|| panic!("actor field {k}"));
        assert!(
            n("batches_received") > 0,
            "actor {} sent nothing",
            a["index"]
        );
        assert_eq!(
            n("batches_sent"),
            n("batches_received") + n("batches_dropped"),
            "{a}"
        );
        assert_eq!(n("batches_dropped"), 0);
        assert_eq!(
            a["finished"], true,
            "actor {} sent no final message",
            a["index"]
        );
        // Version 1 is the initial broadcast: anything higher came from training.
        assert!(
            n("last_policy_version") > 1,
            "weights never reached actor {}",
            a["index"]
        );
        assert!(a["env_steps_per_second"].as_f64().expect("rate") > 0.0);
    }
    assert!(
        actors_of(&run).is_empty(),
        "actor processes outlived the run"
    );
    assert_eq!(
        new_shm_files(&shm_before),
        Vec::<String>::new(),
        "shared memory left behind"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("batch_transit_us") && stdout.contains("dropped"),
        "{stdout}"
    );
}

#[test]
fn ctrl_c_stops_learner_and_actors_and_keeps_the_results() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let shm_before = shm_files();
    let tmp = Scratch::new("ipc-sigint");
    let dir = tmp.join("run");
    let run = unique_run_id("sigint");
    let mut child = start_endless_run(&run, &dir);
    let start = Instant::now();
    interrupt(child.0.id());
    let status = loop {
        if let Some(s) = child.0.try_wait().expect("wait") {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "learner ignored SIGINT"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(130), "interrupted runs exit 130");
    let m = metrics(&dir);
    assert_eq!(m["stop_reason"], "interrupted");
    assert_eq!(m["transitions_dropped"], 0);
    for a in m["actors"].as_array().expect("actors") {
        assert_eq!(
            a["finished"], true,
            "actor {} did not stop in order",
            a["index"]
        );
    }
    assert!(actors_of(&run).is_empty(), "orphaned actors");
    assert_eq!(
        new_shm_files(&shm_before),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}

#[test]
fn actors_exit_when_the_learner_is_killed() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let tmp = Scratch::new("ipc-kill");
    let dir = tmp.join("run");
    let run = unique_run_id("kill");
    let mut child = start_endless_run(&run, &dir);
    child.0.kill().expect("SIGKILL the learner");
    child.0.wait().expect("reap the learner");
    let killed = Instant::now();
    // Actors check the learner's pid at every wait and every batch: they exit within
    // milliseconds; the bound here only keeps a hung actor from hanging the test.
    while !actors_of(&run).is_empty() {
        assert!(
            killed.elapsed() < Duration::from_secs(30),
            "actors outlived their learner"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    for i in 0..2 {
        let log = std::fs::read_to_string(format!("{dir}/actor-{i}.log")).expect("actor log");
        assert!(
            log.contains("learner gone: learner process"),
            "actor {i}: {log}"
        );
    }
}
