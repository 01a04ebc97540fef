//! Remote actors over Zenoh on loopback, with the real binaries and real sessions: a run
//! fed by a local and a remote actor, a killed remote actor and its rejoin, a killed
//! learner, and every way to get the connection wrong. Each run listens on a free port
//! of 127.0.0.1 with scouting off.

use dqn_wire::remote::RunSecret;
use integration_tests::{
    Credentials, KillOnDrop, Scratch, actor_stats, free_endpoint, learner, metrics, serial, signal,
    spawn, stderr_of, u, unique_run_id, wait_exit, wait_for_line,
};
use std::time::{Duration, Instant};
use zenoh::Wait;

const LONG: Duration = Duration::from_secs(180);

/// Starts a learner on run `run` into `dir` listening at `endpoint` with the run secret
/// of `creds`, with `args`.
fn start_learner(
    run: &str,
    dir: &str,
    endpoint: &str,
    creds: &Credentials,
    args: &[&str],
) -> KillOnDrop {
    let secret = creds.secret_args();
    let mut all = vec![
        "train",
        "--run-id",
        run,
        "--out",
        dir,
        "--no-tensorboard",
        "--listen",
        endpoint,
    ];
    all.extend(secret.iter().map(String::as_str));
    all.extend(args);
    spawn("learner", &all)
}

/// Starts a remote actor of run `run` at slot `index`, connecting to `endpoint` with the
/// run secret of `creds`.
fn remote_actor(
    run: &str,
    endpoint: &str,
    index: u32,
    creds: &Credentials,
    args: &[&str],
) -> KillOnDrop {
    let index = index.to_string();
    let secret = creds.secret_args();
    let mut all = vec![
        "--connect",
        endpoint,
        "--run",
        run,
        "--index",
        &index,
        "--connect-timeout",
        "60",
    ];
    all.extend(secret.iter().map(String::as_str));
    all.extend(args);
    spawn("actor", &all)
}

fn transport<'a>(m: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    m["transports"]
        .as_array()
        .expect("transports")
        .iter()
        .find(|t| t["transport"] == name)
        .unwrap_or_else(|| panic!("no {name} transport in {}", m["transports"]))
}

#[test]
fn a_local_and_a_remote_actor_solve_cartpole_together_and_nothing_is_lost() {
    let _s = serial();
    let tmp = Scratch::new("remote-solve");
    let creds = Credentials::make(&tmp.join("creds"));
    let dir = tmp.join("run");
    let run = unique_run_id("rsolve");
    let endpoint = free_endpoint("tcp");
    // The remote actor first: it tries again until the learner answers.
    let mut remote = remote_actor(&run, &endpoint, 1, &creds, &[]);
    let mut l = start_learner(
        &run,
        &dir,
        &endpoint,
        &creds,
        &[
            "--actors",
            "1",
            "--remote-actors",
            "1",
            // A fixed budget, not --until-solved: the local actor alone solves CartPole in
            // about 2 s, before a remote actor on a loaded machine may have joined.
            "--max-env-steps",
            "150000",
        ],
    );
    let status = wait_exit(&mut l, LONG);
    let err = stderr_of(&mut l);
    assert!(status.success(), "{err}");
    let r = wait_exit(&mut remote, LONG);
    let remote_err = stderr_of(&mut remote);
    assert!(r.success(), "{remote_err}");
    let m = metrics(&dir);
    assert_eq!(m["solved"], true, "{m}");
    for (index, via) in [(0, "iceoryx2"), (1, "zenoh")] {
        let a = actor_stats(&m, index);
        assert_eq!(a.len(), 1, "{a:?}");
        let a = &a[0];
        assert_eq!(a["transport"], via);
        assert!(
            u(&a["batches_received"]) > 0,
            "{via} actor sent nothing: {a}"
        );
        assert_eq!(a["batches_sent"], a["batches_received"], "{a}");
        assert_eq!(a["batches_dropped"], 0);
        assert_eq!(a["finished"], true, "{a}");
    }
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    assert_eq!(m["batches_overflowed"], 0);
    let z = transport(&m, "zenoh");
    assert!(u(&z["credit_round_trip_us"]["count"]) > 0, "{z}");
    assert!(u(&z["weights_round_trip_us"]["count"]) > 0, "{z}");
    let i = transport(&m, "iceoryx2");
    assert!(u(&i["credit_round_trip_us"]["count"]) > 0, "{i}");
    assert!(
        remote_err.contains("claimed slot 1"),
        "the remote actor says what it got: {remote_err}"
    );
}

#[test]
fn synthetic_transitions_of_8_128_and_4096_values_cross_both_transports_whole() {
    let _s = serial();
    let tmp = Scratch::new("remote-wide");
    let creds = Credentials::make(&tmp.join("creds"));
    for dim in ["8", "128", "4096"] {
        let env = format!("synthetic:{dim}");
        let dir = tmp.join(&format!("d{dim}"));
        let run = unique_run_id("rwide");
        let endpoint = free_endpoint("tcp");
        // Slot 0 remote (Zenoh), slot 1 joined by hand over iceoryx2: the remote actor
        // claims first, so that both feed the run before its budget is spent.
        let mut l = start_learner(
            &run,
            &dir,
            &endpoint,
            &creds,
            &[
                "--env",
                &env,
                "--hidden",
                "32",
                "--actors",
                "0",
                "--remote-actors",
                "1",
                "--join-slots",
                "1",
                "--buffer-size",
                "8192",
                "--max-env-steps",
                "12000",
            ],
        );
        wait_for_line(&mut l, "listening on", LONG);
        let actor_args = ["--env", env.as_str(), "--hidden", "32"];
        let mut remote = remote_actor(&run, &endpoint, 0, &creds, &actor_args);
        wait_for_line(&mut remote, "claimed slot 0", LONG);
        let mut local = spawn(
            "actor",
            &[&["--run", run.as_str(), "--index", "1"][..], &actor_args].concat(),
        );
        assert!(wait_exit(&mut l, LONG).success(), "D = {dim}");
        for (a, via) in [(&mut remote, "remote"), (&mut local, "local")] {
            let status = wait_exit(a, LONG);
            assert!(status.success(), "D = {dim}: the {via} actor: {status:?}");
        }
        let m = metrics(&dir);
        assert_eq!(m["evaluation"], "actor_episodes", "D = {dim}: {m}");
        for (index, via) in [(0, "zenoh"), (1, "iceoryx2")] {
            let a = &actor_stats(&m, index)[0];
            assert_eq!(a["transport"], via, "D = {dim}");
            assert!(
                u(&a["batches_received"]) > 0,
                "D = {dim}: {via} sent nothing: {a}"
            );
            assert_eq!(a["batches_sent"], a["batches_received"], "D = {dim}: {a}");
            assert_eq!(a["transitions_rejected_by_learner"], 0, "D = {dim}: {a}");
        }
        assert_eq!(m["transitions_dropped"], 0, "D = {dim}: {m}");
        assert_eq!(
            m["transitions_sent"], m["transitions_received"],
            "D = {dim}"
        );
        assert_eq!(m["batches_bad_header"], 0, "D = {dim}: {m}");
        // Every record's head came through: each episode is the env's 100 steps, 0 or
        // 1 a step.
        let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes");
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let (ret, length): (f64, f64) =
                (f[2].parse().expect("return"), f[3].parse().expect("length"));
            assert_eq!(length, 100.0, "D = {dim}: {line}");
            assert!(
                (0.0..=100.0).contains(&ret) && ret.fract() == 0.0,
                "D = {dim}: {line}"
            );
        }
    }
}

#[test]
fn a_killed_remote_actor_is_counted_lost_and_a_new_one_rejoins_its_slot() {
    let _s = serial();
    let tmp = Scratch::new("remote-kill");
    let creds = Credentials::make(&tmp.join("creds"));
    let dir = tmp.join("run");
    let run = unique_run_id("rkill");
    let endpoint = free_endpoint("tcp");
    let mut l = start_learner(
        &run,
        &dir,
        &endpoint,
        &creds,
        &[
            "--actors",
            "1",
            "--remote-actors",
            "1",
            "--max-env-steps",
            "100000000",
            "--max-seconds",
            "150",
        ],
    );
    let mut first = remote_actor(&run, &endpoint, 1, &creds, &[]);
    wait_for_line(&mut first, "claimed slot 1", LONG);
    std::thread::sleep(Duration::from_millis(500));
    signal(first.0.id(), libc::SIGKILL);
    let killed = Instant::now();
    let _ = wait_exit(&mut first, LONG);
    wait_for_line(&mut l, "actor 1 (joined by hand over zenoh) is gone", LONG);
    eprintln!(
        "the learner freed the killed remote actor's slot {:?} after the kill",
        killed.elapsed()
    );
    let mut second = remote_actor(&run, &endpoint, 1, &creds, &[]);
    wait_for_line(&mut second, "claimed slot 1", LONG);
    std::thread::sleep(Duration::from_millis(500));
    signal(l.0.id(), libc::SIGINT);
    let status = wait_exit(&mut l, LONG);
    assert_eq!(status.code(), Some(130));
    assert!(wait_exit(&mut second, LONG).success());
    let m = metrics(&dir);
    let slot = actor_stats(&m, 1);
    assert_eq!(slot.len(), 2, "{slot:?}");
    let (lost, rejoined) = (&slot[0], &slot[1]);
    let how = lost["crashed"].as_str().expect("the killed one is lost");
    assert!(how.contains("liveliness token disappeared"), "{how}");
    assert!(u(&lost["batches_received"]) > 0, "its batches are kept");
    assert_eq!(lost["batches_dropped"], 0, "complete batches all arrived");
    assert_eq!(rejoined["transport"], "zenoh");
    assert_eq!(rejoined["finished"], true, "{rejoined}");
    assert!(u(&rejoined["batches_received"]) > 0);
    assert_eq!(rejoined["batches_sent"], rejoined["batches_received"]);
    assert_ne!(lost["generation"], rejoined["generation"]);
    let local = &actor_stats(&m, 0)[0];
    assert_eq!(
        local["finished"], true,
        "the run went on with its local actor"
    );
}

#[test]
fn a_remote_actor_exits_within_two_seconds_of_its_learner_being_killed() {
    let _s = serial();
    let tmp = Scratch::new("remote-learner-kill");
    let creds = Credentials::make(&tmp.join("creds"));
    let dir = tmp.join("run");
    let run = unique_run_id("rlk");
    let endpoint = free_endpoint("tcp");
    let mut l = start_learner(
        &run,
        &dir,
        &endpoint,
        &creds,
        &[
            "--actors",
            "0",
            "--remote-actors",
            "1",
            "--max-env-steps",
            "100000000",
            "--max-seconds",
            "150",
        ],
    );
    let mut a = remote_actor(&run, &endpoint, 0, &creds, &[]);
    wait_for_line(&mut a, "claimed slot 0", LONG);
    std::thread::sleep(Duration::from_millis(300));
    signal(l.0.id(), libc::SIGKILL);
    let killed = Instant::now();
    let status = wait_exit(&mut a, LONG);
    let took = killed.elapsed();
    let _ = wait_exit(&mut l, LONG);
    eprintln!("the remote actor exited {took:?} after its learner was killed");
    assert_eq!(status.code(), Some(1));
    assert!(
        took <= Duration::from_secs(2),
        "a 1 s lease: the actor took {took:?}"
    );
}

#[test]
fn wrong_endpoints_ports_runs_and_networks_get_clear_errors() {
    let _s = serial();
    let tmp = Scratch::new("remote-errors");
    let creds = Credentials::make(&tmp.join("creds"));
    let run = unique_run_id("rerr");
    let free = free_endpoint("tcp");

    let secret = creds.secret_args();
    // An actor that finds nobody gives up after its connect timeout, saying so.
    let out = std::process::Command::new(integration_tests::bin("actor"))
        .args([
            "--connect",
            &free,
            "--run",
            &run,
            "--index",
            "0",
            "--connect-timeout",
            "1",
        ])
        .args(&secret)
        .output()
        .expect("actor starts");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("nothing answers at"), "{err}");
    for (args, needle) in [
        (vec!["--connect", "127.0.0.1:7447"], "--connect"),
        (vec!["--connect", "tcp/127.0.0.1:0"], "port 0"),
        (vec!["--connect", &free, "--lease", "0.01"], "--lease"),
        (vec!["--lease", "1"], "--connect"),
    ] {
        let mut all = vec!["--run", "r", "--index", "0"];
        all.extend(&args);
        if args[0] == "--connect" {
            all.extend(secret.iter().map(String::as_str));
        }
        let out = std::process::Command::new(integration_tests::bin("actor"))
            .args(&all)
            .output()
            .expect("actor starts");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }

    // Learner usage errors.
    let dir = tmp.join("never");
    for (args, needle) in [
        (
            vec!["--listen", "udp/127.0.0.1:7447", "--remote-actors", "1"],
            "--listen",
        ),
        (vec!["--remote-actors", "1"], "--listen"),
        (vec!["--listen", free.as_str()], "--remote-actors"),
        (
            vec![
                "--listen",
                free.as_str(),
                "--remote-actors",
                "1",
                "--lease",
                "0",
            ],
            "--lease",
        ),
        (
            vec![
                "--listen",
                free.as_str(),
                "--remote-actors",
                "1",
                "--engine",
                "sync",
            ],
            "ipc",
        ),
        (
            vec![
                "--actors",
                "250",
                "--remote-actors",
                "5",
                "--listen",
                free.as_str(),
            ],
            "--remote-actors",
        ),
    ] {
        let mut all = vec!["train", "--out", &dir, "--max-env-steps", "100"];
        all.extend(&args);
        let out = learner(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }

    // A port in use.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let busy = format!("tcp/127.0.0.1:{}", taken.local_addr().expect("addr").port());
    let out = learner(&[
        "train",
        "--out",
        &dir,
        "--listen",
        &busy,
        "--remote-actors",
        "1",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("Address already in use"), "{err}");
    assert!(err.contains("another port with --listen"), "{err}");
    drop(taken);

    // A live learner: another run id, another network, a local slot, another layout.
    let endpoint = free_endpoint("tcp");
    let live = tmp.join("live");
    let mut l = start_learner(
        &run,
        &live,
        &endpoint,
        &creds,
        &[
            "--actors",
            "1",
            "--remote-actors",
            "1",
            "--max-env-steps",
            "100000000",
            "--max-seconds",
            "150",
        ],
    );
    wait_for_line(&mut l, "listening on", LONG);
    let refused = |index: &str, extra: &[&str], needle: &str| {
        let mut all = vec![
            "--connect",
            endpoint.as_str(),
            "--run",
            run.as_str(),
            "--index",
            index,
            "--connect-timeout",
            "30",
        ];
        all.extend(secret.iter().map(String::as_str));
        all.extend(extra);
        let out = std::process::Command::new(integration_tests::bin("actor"))
            .args(&all)
            .output()
            .expect("actor starts");
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(1), "{extra:?}: {err}");
        assert!(err.contains(needle), "{extra:?}: {err}");
    };
    refused("1", &["--hidden", "16"], "give the learner's --hidden");
    refused("1", &["--env", "acrobot"], "--env");
    refused("0", &[], "other transport");
    refused("3", &[], "other transport");
    let other_run = {
        let out = std::process::Command::new(integration_tests::bin("actor"))
            .args([
                "--connect",
                &endpoint,
                "--run",
                "no-such-run",
                "--index",
                "1",
                "--connect-timeout",
                "2",
            ])
            .args(&secret)
            .output()
            .expect("actor starts");
        assert_eq!(out.status.code(), Some(1));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    assert!(
        other_run.contains("no learner of run 'no-such-run' is there"),
        "{other_run}"
    );

    // Bytes that are no message, straight from a Zenoh peer holding the run secret:
    // counted, never used.
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        config.insert_json5(k, &v).expect("config");
    }
    let session = zenoh::open(config)
        .wait()
        .expect("a session to the learner");
    let key = format!("dqn/{run}/batches/1");
    let publisher = session.declare_publisher(key).wait().expect("publisher");
    let run_secret = RunSecret::read(creds.file("run-secret").as_ref()).expect("the run secret");
    let mut other_layout = vec![0u8; 120];
    other_layout[0] = 99;
    for mut bytes in [vec![1u8, 2, 3], other_layout] {
        run_secret.seal(&mut bytes);
        publisher.put(bytes).wait().expect("put");
    }
    std::thread::sleep(Duration::from_millis(500));
    drop(publisher);
    session.close().wait().expect("close");
    signal(l.0.id(), libc::SIGINT);
    assert_eq!(wait_exit(&mut l, LONG).code(), Some(130));
    let m = metrics(&live);
    assert!(u(&m["batches_bad_layout"]) >= 1, "{m}");
    assert!(u(&m["batches_bad_header"]) >= 1, "{m}");
    assert!(u(&m["claims_refused"]) >= 2, "{m}");
}
