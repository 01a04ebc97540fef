//! The multi-process engine with real `learner` and `actor` processes over iceoryx2.

use integration_tests::{
    KillOnDrop, Scratch, actor_of, actors_of, bin, learner, metrics, new_shm_files, serial,
    shm_files, signal, unique_run_id,
};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Starts a learner with 2 actors and an endless budget, and waits until it is training
/// (episodes are being recorded).
fn start_endless_run(run: &str, dir: &str) -> KillOnDrop {
    start_run(run, dir, &["--max-env-steps", "100000000"])
}

/// Starts a learner with 2 actors and `extra` flags, and waits until it is training.
fn start_run(run: &str, dir: &str, extra: &[&str]) -> KillOnDrop {
    let child = Command::new(bin("learner"))
        .args(["train", "--engine", "ipc", "--actors", "2"])
        .args(extra)
        .args(["--run-id", run, "--out", dir])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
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
    let _serial = serial();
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
fn actors_stepping_several_envs_each_solve_cartpole_losing_nothing() {
    let _serial = serial();
    let tmp = Scratch::new("ipc-envs");
    let dir = tmp.join("run");
    let run = unique_run_id("envs");
    let out = learner(&[
        "train",
        "--engine",
        "ipc",
        "--actors",
        "2",
        "--envs-per-actor",
        "8",
        "--until-solved",
        "--max-env-steps",
        "150000",
        "--run-id",
        &run,
        "--out",
        &dir,
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "learner failed: {stderr}");
    let m = metrics(&dir);
    assert_eq!(m["solved"], true, "{m}");
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    let config = std::fs::read_to_string(format!("{dir}/config.json")).expect("config.json");
    assert!(config.contains("\"envs_per_actor\": 8"), "{config}");
    for a in m["actors"].as_array().expect("actors") {
        assert_eq!(a["finished"], true, "{a}");
        assert_eq!(a["batches_dropped"], 0, "{a}");
        assert!(a["batches_received"].as_u64().expect("count") > 0, "{a}");
    }
    // The actors were told to step 8 envs each.
    for i in 0..2 {
        let log = std::fs::read_to_string(format!("{dir}/actor-{i}.log")).expect("actor log");
        assert!(log.contains("stepping 8 env(s)"), "{log}");
    }
}

/// Waits for `child` to exit (bounded, so that a hang fails instead of hanging).
fn wait_exit(child: &mut KillOnDrop, what: &str) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.0.try_wait().expect("wait") {
            return s;
        }
        assert!(start.elapsed() < Duration::from_secs(120), "{what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The learner's stderr, once it has exited.
fn stderr_of(child: &mut KillOnDrop) -> String {
    let mut text = String::new();
    if let Some(mut e) = child.0.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut text);
    }
    text
}

#[test]
fn ctrl_c_stops_learner_and_actors_and_keeps_the_results() {
    stops_cleanly_on(libc::SIGINT, "sigint");
}

#[test]
fn sigterm_stops_learner_and_actors_and_keeps_the_results() {
    stops_cleanly_on(libc::SIGTERM, "sigterm");
}

fn stops_cleanly_on(sig: libc::c_int, tag: &str) {
    let _serial = serial();
    let shm_before = shm_files();
    let tmp = Scratch::new(tag);
    let dir = tmp.join("run");
    let run = unique_run_id(tag);
    let mut child = start_endless_run(&run, &dir);
    signal(child.0.id(), sig);
    let status = wait_exit(&mut child, "learner ignored the signal");
    assert_eq!(status.code(), Some(130), "interrupted runs exit 130");
    let m = metrics(&dir);
    assert_eq!(m["stop_reason"], "interrupted");
    assert!(
        std::path::Path::new(&format!("{dir}/checkpoint.safetensors")).is_file(),
        "a signal-stopped run writes a checkpoint"
    );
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
    let _serial = serial();
    let shm_before = shm_files();
    let tmp = Scratch::new("ipc-kill");
    let dir = tmp.join("run");
    let run = unique_run_id("kill");
    let mut child = start_endless_run(&run, &dir);
    child.0.kill().expect("SIGKILL the learner");
    child.0.wait().expect("reap the learner");
    let killed = Instant::now();
    // Actors look at the learner's process at every wait and before batches (at most
    // every 10 ms): they exit within milliseconds, well inside the 2 s a user expects.
    while !actors_of(&run).is_empty() {
        assert!(
            killed.elapsed() < Duration::from_secs(30),
            "actors outlived their learner"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let took = killed.elapsed();
    for i in 0..2 {
        let log = std::fs::read_to_string(format!("{dir}/actor-{i}.log")).expect("actor log");
        assert!(
            log.contains("learner gone: learner process"),
            "actor {i}: {log}"
        );
    }
    eprintln!("actors exited {took:?} after the learner was killed");
    // The exiting actors' iceoryx2 nodes clean up the dead learner's resources, unless
    // both exit at once and each sees the other still using them (more so on a loaded
    // machine): then the next run on this host removes them, and says so.
    if !new_shm_files(&shm_before).is_empty() {
        the_next_run_removes_what_is_left(&tmp.join("next"), &shm_before);
    }
}

/// Runs a short ipc run into `dir` and checks that it removed the shared memory left
/// since `shm_before`, saying so, and left nothing of its own.
fn the_next_run_removes_what_is_left(dir: &str, shm_before: &std::collections::BTreeSet<String>) {
    let next = learner(&[
        "train",
        "--engine",
        "ipc",
        "--max-env-steps",
        "3000",
        "--learning-starts",
        "500",
        "--final-eval-episodes",
        "2",
        "--run-id",
        &unique_run_id("after-crash"),
        "--out",
        dir,
    ]);
    let stderr = String::from_utf8_lossy(&next.stderr);
    assert!(next.status.success(), "{stderr}");
    assert!(
        stderr.contains("removed the stale shared-memory resources"),
        "{stderr}"
    );
    assert_eq!(
        new_shm_files(shm_before),
        Vec::<String>::new(),
        "stale shared memory survived the next run"
    );
}

/// Starts an endless run and kills it all at once: actors frozen, learner and actors
/// killed, so nobody cleans up.
fn crash_a_run(dir: &str, run: &str) {
    let mut child = start_endless_run(run, dir);
    let actors = actors_of(run);
    for &a in &actors {
        signal(a, libc::SIGSTOP);
    }
    child.0.kill().expect("SIGKILL the learner");
    child.0.wait().expect("reap the learner");
    for &a in &actors {
        signal(a, libc::SIGKILL);
    }
    let start = Instant::now();
    while !actors_of(run).is_empty() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "actors survived SIGKILL"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn the_next_run_removes_the_stale_shared_memory_of_a_crashed_run() {
    let _serial = serial();
    let shm_before = shm_files();
    let tmp = Scratch::new("ipc-stale");
    // iceoryx2's dead-node cleanup is machine-wide, not per run: any other iceoryx2
    // process that cleans up at that moment (an actor of an earlier test still exiting,
    // say) can remove the crashed run's files before this test looks. Then the crash is
    // staged again, a few times at most.
    let mut staged = false;
    for attempt in 0..3 {
        crash_a_run(&tmp.join(&format!("run{attempt}")), &unique_run_id("stale"));
        if !new_shm_files(&shm_before).is_empty() {
            staged = true;
            break;
        }
    }
    assert!(
        staged,
        "a crashed run leaves its shared memory (else this test checks nothing)"
    );
    the_next_run_removes_what_is_left(&tmp.join("next"), &shm_before);
}

#[test]
fn a_killed_actor_is_respawned_and_nothing_is_lost() {
    let _serial = serial();
    let shm_before = shm_files();
    let tmp = Scratch::new("ipc-actor-kill");
    let dir = tmp.join("run");
    let run = unique_run_id("actor-kill");
    let mut child = start_run(&run, &dir, &["--max-env-steps", "40000"]);
    let victim = actor_of(&run, 0).expect("actor 0 runs");
    signal(victim, libc::SIGKILL);
    let status = wait_exit(&mut child, "run did not finish after an actor was killed");
    let stderr = stderr_of(&mut child);
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("respawned it"), "{stderr}");
    let m = metrics(&dir);
    assert_eq!(m["env_steps"], 40000);
    assert_eq!(m["actor_restarts"], 1);
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_rejected"], 0);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    let actors = m["actors"].as_array().expect("actors");
    assert_eq!(actors.len(), 3, "two first incarnations and one respawn");
    let dead: Vec<_> = actors.iter().filter(|a| !a["crashed"].is_null()).collect();
    assert_eq!(dead.len(), 1);
    assert_eq!(dead[0]["index"], 0);
    assert!(
        dead[0]["crashed"]
            .as_str()
            .expect("how")
            .contains("signal 9")
    );
    let respawn = actors
        .iter()
        .find(|a| a["index"] == 0 && a["generation"] != 0)
        .expect("respawned incarnation");
    assert!(respawn["batches_received"].as_u64().expect("received") > 0);
    assert_eq!(respawn["finished"], true);
    assert!(actors_of(&run).is_empty(), "orphaned actors");
    assert_eq!(new_shm_files(&shm_before), Vec::<String>::new());
}

#[test]
fn with_no_restarts_left_the_run_goes_on_with_the_other_actor() {
    let _serial = serial();
    let tmp = Scratch::new("ipc-no-restart");
    let dir = tmp.join("run");
    let run = unique_run_id("no-restart");
    let mut child = start_run(
        &run,
        &dir,
        &["--max-env-steps", "60000", "--actor-restarts", "0"],
    );
    signal(actor_of(&run, 1).expect("actor 1 runs"), libc::SIGKILL);
    let status = wait_exit(&mut child, "run did not finish without its actor");
    let stderr = stderr_of(&mut child);
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("restart limit 0 reached"), "{stderr}");
    let m = metrics(&dir);
    assert_eq!(m["env_steps"], 60000);
    assert_eq!(m["actor_restarts"], 0);
    assert_eq!(m["transitions_dropped"], 0);
}

#[test]
fn two_concurrent_runs_never_see_each_others_data() {
    let _serial = serial();
    let tmp = Scratch::new("ipc-isolation");
    let (run_a, run_b) = (unique_run_id("iso-a"), unique_run_id("iso-b"));
    let (dir_a, dir_b) = (tmp.join("a"), tmp.join("b"));
    let mut a = start_run(
        &run_a,
        &dir_a,
        &["--max-env-steps", "100000", "--seed", "1"],
    );
    let mut b = start_run(&run_b, &dir_b, &["--max-env-steps", "80000", "--seed", "2"]);
    // A third learner with a run id in use is refused, and disturbs neither.
    let clash = learner(&[
        "train",
        "--engine",
        "ipc",
        "--run-id",
        &run_a,
        "--out",
        &tmp.join("clash"),
    ]);
    assert!(!clash.status.success());
    assert!(
        String::from_utf8_lossy(&clash.stderr).contains("another learner using this run id"),
        "{clash:?}"
    );
    for (child, dir, steps) in [(&mut a, &dir_a, 100000), (&mut b, &dir_b, 80000)] {
        let status = wait_exit(child, "concurrent run did not finish");
        assert!(status.success(), "{}", stderr_of(child));
        let m = metrics(dir);
        assert_eq!(m["env_steps"], steps);
        assert_eq!(m["transitions_dropped"], 0);
        assert_eq!(m["batches_bad_layout"], 0);
        let actors = m["actors"].as_array().expect("actors");
        assert_eq!(actors.len(), 2, "only this run's two actors: {actors:?}");
        let received: u64 = actors
            .iter()
            .map(|x| x["transitions_received"].as_u64().expect("received"))
            .sum();
        assert_eq!(received, m["transitions_received"].as_u64().expect("total"));
        assert_eq!(m["transitions_sent"], m["transitions_received"]);
    }
}

/// `(batches sent, weight updates)` from the summary line of an actor's log.
fn actor_summary(log: &str) -> Option<(u64, u64)> {
    let line = log.lines().find(|l| l.contains("batches sent"))?;
    let number_before = |what: &str| -> Option<u64> {
        let head = &line[..line.find(what)?];
        head.split_whitespace().last()?.parse().ok()
    };
    Some((
        number_before(" batches sent")?,
        number_before(" weight updates")?,
    ))
}

#[test]
fn many_actors_all_deliver_and_idle_ones_sleep_through_weight_broadcasts() {
    let _serial = serial();
    let tmp = Scratch::new("ipc-many");
    let dir = tmp.join("run");
    let run = unique_run_id("many");
    // More actors than iceoryx2's default of 20 nodes per service.
    let actors = 24;
    let out = learner(&[
        "train",
        "--engine",
        "ipc",
        "--actors",
        &actors.to_string(),
        "--max-env-steps",
        "40000",
        "--learning-starts",
        "2000",
        "--eval-every",
        "100000",
        "--final-eval-episodes",
        "1",
        "--run-id",
        &run,
        "--out",
        &dir,
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "learner failed: {stderr}");
    assert!(!stderr.contains("did not stop"), "{stderr}");
    let m = metrics(&dir);
    assert_eq!(m["transitions_dropped"], 0);
    let published = m["weights_published"].as_u64().expect("weights_published");
    let listed = m["actors"].as_array().expect("actors");
    assert_eq!(listed.len(), actors, "every slot was claimed once");
    for a in listed {
        assert!(
            a["batches_received"].as_u64().expect("received") > 0,
            "actor {} delivered nothing",
            a["index"]
        );
        assert_eq!(a["finished"], true, "actor {} did not finish", a["index"]);
    }
    for i in 0..actors {
        let log = std::fs::read_to_string(format!("{dir}/actor-{i}.log")).expect("actor log");
        let (batches, loads) = actor_summary(&log).unwrap_or_else(|| panic!("summary: {log}"));
        // An actor takes the newest weights when it starts a batch, never in between.
        assert!(
            loads <= batches + 1,
            "actor {i} loaded weights {loads} times for {batches} batches"
        );
        assert!(
            loads < published,
            "actor {i} loaded every one of {published} broadcasts"
        );
    }
}

#[test]
fn a_run_of_256_slots_takes_an_actor_in_its_last_slot_and_none_beyond() {
    let _serial = serial();
    let tmp = Scratch::new("ipc-256-slots");
    let dir = tmp.join("run");
    let run = unique_run_id("slots");
    let before = shm_files();
    let mut l = integration_tests::spawn(
        "learner",
        &[
            "train",
            "--engine",
            "ipc",
            "--actors",
            "0",
            "--join-slots",
            "256",
            "--max-env-steps",
            "8000",
            "--learning-starts",
            "1000",
            "--final-eval-episodes",
            "1",
            "--run-id",
            &run,
            "--out",
            &dir,
        ],
    );
    let beyond = Command::new(bin("actor"))
        .args(["--run", &run, "--index", "256", "--connect-timeout", "1"])
        .output()
        .expect("actor starts");
    let err = String::from_utf8_lossy(&beyond.stderr);
    assert_eq!(beyond.status.code(), Some(2), "{err}");
    assert!(err.contains("must be below 256"), "{err}");
    let last = Command::new(bin("actor"))
        .args(["--run", &run, "--index", "255", "--seed", "4"])
        .args(["--connect-timeout", "60"])
        .output()
        .expect("actor starts");
    let err = String::from_utf8_lossy(&last.stderr);
    assert!(last.status.success(), "{err}");
    assert!(err.contains("claimed slot 255"), "{err}");
    let status = wait_exit(&mut l, "the learner did not finish");
    let err = stderr_of(&mut l);
    assert!(status.success(), "{err}");
    let m = metrics(&dir);
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    let listed = m["actors"].as_array().expect("actors");
    assert_eq!(listed.len(), 1, "{listed:?}");
    assert_eq!(listed[0]["index"], 255);
    assert!(listed[0]["batches_received"].as_u64().expect("received") > 0);
    assert_eq!(
        new_shm_files(&before),
        Vec::<String>::new(),
        "shm left behind"
    );
}
