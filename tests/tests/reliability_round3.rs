//! The third adversarial round, with the real binaries: files that would block a read,
//! signals that used to kill a run, a closed or full stdout, leases, ports, budgets and
//! logs at resume, refused starts that must leave nothing, and flags that must be refused
//! before anything is created. The ones that need a small filesystem of their own (a
//! full /dev/shm, a full disk) mount a tmpfs in a mount namespace: they need root and
//! unshare, and scripts/test runs them where those are.

use integration_tests::{
    Credentials, Scratch, actor_stats, free_endpoint, learner, metrics, serial, signal, spawn,
    stderr_of, unique_run_id, wait_exit, wait_for_episodes, wait_for_line,
};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

const LONG: Duration = Duration::from_secs(120);

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Names and sizes of the entries of `dir`, to see that a refused command changed
/// nothing.
fn listing(dir: &str) -> Vec<(String, u64)> {
    let mut v: Vec<(String, u64)> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| {
            let e = e.expect("entry");
            (
                e.file_name().to_string_lossy().into_owned(),
                e.metadata().map_or(0, |m| m.len()),
            )
        })
        .collect();
    v.sort();
    v
}

/// `learner train` with one remote actor slot and none local, listening at `endpoint`,
/// into `dir`, with `extra`.
fn remote_only<'a>(endpoint: &'a str, dir: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut all = vec![
        "train",
        "--actors",
        "0",
        "--remote-actors",
        "1",
        "--listen",
        endpoint,
        "--out",
        dir,
    ];
    all.extend(extra);
    all
}

/// Waits for `child` to exit with the usage-error code 2; returns its stderr.
fn refused(child: &mut integration_tests::KillOnDrop) -> String {
    let status = wait_exit(child, LONG);
    let err = stderr_of(child);
    assert_eq!(status.code(), Some(2), "{err}");
    err
}

fn mkfifo(path: &str) {
    let c = std::ffi::CString::new(path).expect("path");
    // SAFETY: a valid NUL-terminated path and a mode.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
}

/// A short ipc run into `dir` that checkpoints, for the resume tests.
fn checkpointed_run(dir: &str, steps: &str) {
    let out = learner(&[
        "train",
        "--actors",
        "1",
        "--max-env-steps",
        steps,
        "--checkpoint-every",
        "1000",
        "--no-tensorboard",
        "--run-id",
        &unique_run_id("ck"),
        "--out",
        dir,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn a_fifo_as_run_secret_or_tls_key_is_refused_at_once_and_leaves_nothing() {
    let _s = serial();
    let tmp = Scratch::new("fifo");
    let fifo = tmp.join("secret");
    mkfifo(&fifo);
    let dir = tmp.join("run");
    let endpoint = free_endpoint("tcp");
    let run = unique_run_id("fifo");
    let mut l = spawn(
        "learner",
        &remote_only(
            &endpoint,
            &dir,
            &[
                "--run-secret-file",
                &fifo,
                "--max-env-steps",
                "1000",
                "--run-id",
                &run,
            ],
        ),
    );
    let err = refused(&mut l);
    assert!(err.contains("not a regular file (a FIFO)"), "{err}");
    assert!(
        !Path::new(&dir).exists(),
        "a refused start leaves no run directory"
    );
    let mut a = spawn(
        "actor",
        &[
            "--run",
            "r",
            "--index",
            "0",
            "--connect",
            &endpoint,
            "--run-secret-file",
            &fifo,
        ],
    );
    let err = refused(&mut a);
    assert!(err.contains("FIFO"), "{err}");
    // A FIFO as TLS key is refused as well, and a key others may read.
    let creds = Credentials::make(&tmp.join("creds"));
    let quic = free_endpoint("quic");
    for (key, needle) in [
        (fifo.clone(), "FIFO"),
        (tmp.join("open-key.pem"), "chmod 600"),
    ] {
        if !Path::new(&key).exists() {
            std::fs::copy(creds.file("learner-key.pem"), &key).expect("copy");
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).expect("chmod");
        }
        let (ca, cert, secret) = (
            creds.file("ca.pem"),
            creds.file("learner.pem"),
            creds.file("run-secret"),
        );
        let out = learner(&remote_only(
            &quic,
            &dir,
            &[
                "--tls-ca",
                &ca,
                "--tls-cert",
                &cert,
                "--tls-key",
                &key,
                "--run-secret-file",
                &secret,
            ],
        ));
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        assert!(stderr(&out).contains(needle), "{}", stderr(&out));
        assert!(!Path::new(&dir).exists());
    }
}

#[test]
fn sighup_and_sigquit_stop_a_run_cleanly_and_the_usr_signals_are_ignored() {
    let _s = serial();
    let tmp = Scratch::new("hup");
    for (engine, sig) in [("ipc", libc::SIGHUP), ("sync", libc::SIGQUIT)] {
        let dir = tmp.join(engine);
        let mut child = spawn(
            "learner",
            &[
                "train",
                "--engine",
                engine,
                "--max-env-steps",
                "100000000",
                "--no-tensorboard",
                "--run-id",
                &unique_run_id("hup"),
                "--out",
                &dir,
            ],
        );
        wait_for_episodes(&mut child, &dir, 5, LONG);
        signal(child.0.id(), libc::SIGUSR1);
        signal(child.0.id(), libc::SIGUSR2);
        std::thread::sleep(Duration::from_millis(300));
        assert!(
            matches!(child.0.try_wait(), Ok(None)),
            "a USR signal ended the run: {}",
            stderr_of(&mut child)
        );
        signal(child.0.id(), sig);
        let status = wait_exit(&mut child, LONG);
        let err = stderr_of(&mut child);
        assert_eq!(status.code(), Some(130), "{engine}: {err}");
        assert!(err.contains("stopped by SIG"), "{err}");
        assert_eq!(metrics(&dir)["stop_reason"], "interrupted");
        assert!(Path::new(&dir).join("checkpoint.safetensors").is_file());
    }
}

/// Runs `learner args` with stdout a pipe whose reader is gone (`| true`).
fn with_closed_stdout(args: &[&str]) -> Output {
    let mut child = Command::new(integration_tests::bin("learner"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("learner starts");
    drop(child.stdout.take());
    child.wait_with_output().expect("learner ends")
}

#[test]
fn a_closed_or_full_stdout_never_panics_and_the_run_still_ends_whole() {
    let tmp = Scratch::new("stdout");
    let dir = tmp.join("run");
    let train = [
        "train",
        "--engine",
        "sync",
        "--max-env-steps",
        "3000",
        "--no-tensorboard",
        "--out",
        &dir,
    ];
    let out = with_closed_stdout(&train);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(!stderr(&out).contains("panicked"), "{}", stderr(&out));
    assert_eq!(metrics(&dir)["stop_reason"], "budget");
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full");
    let dir2 = tmp.join("full");
    let mut args = train.to_vec();
    *args.last_mut().expect("out") = &dir2;
    let out = Command::new(integration_tests::bin("learner"))
        .args(&args)
        .stdout(full)
        .output()
        .expect("learner");
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("output lost: stdout failed"), "{err}");
    assert!(Path::new(&dir2).join("metrics.json").is_file());
    for args in [
        vec!["tls-certs", "--out", &tmp.join("certs")],
        vec!["qlearn", "--episodes", "20", "--out", &tmp.join("q")],
        vec!["plot", &tmp.join("nothing")],
    ] {
        let out = with_closed_stdout(&args);
        assert!(
            !stderr(&out).contains("panicked"),
            "{args:?}: {}",
            stderr(&out)
        );
        assert_ne!(out.status.code(), Some(101), "{args:?}");
    }
}

#[test]
fn the_learner_holds_a_remote_actor_to_its_own_lease_and_says_how_it_ended() {
    let _s = serial();
    let tmp = Scratch::new("lease");
    let creds = Credentials::make(&tmp.join("creds"));
    let dir = tmp.join("run");
    let run = unique_run_id("lease");
    let endpoint = free_endpoint("tcp");
    let secret = creds.secret_args();
    let mut extra = vec![
        "--lease",
        "1",
        "--actor-stall-timeout",
        "30",
        "--max-env-steps",
        "100000000",
        "--max-seconds",
        "60",
        "--no-tensorboard",
        "--run-id",
        &run,
    ];
    extra.extend(secret.iter().map(String::as_str));
    let mut l = spawn("learner", &remote_only(&endpoint, &dir, &extra));
    let mut all = vec![
        "--connect",
        &endpoint,
        "--run",
        &run,
        "--index",
        "0",
        "--lease",
        "3600",
        "--connect-timeout",
        "60",
    ];
    all.extend(secret.iter().map(String::as_str));
    let mut actor = spawn("actor", &all);
    wait_for_line(&mut actor, "claimed slot 0", LONG);
    wait_for_episodes(&mut l, &dir, 5, LONG);
    signal(actor.0.id(), libc::SIGSTOP);
    let line = wait_for_line(&mut l, "actor 0", Duration::from_secs(25));
    assert!(line.contains("past the learner's 1.0 s lease"), "{line}");
    signal(actor.0.id(), libc::SIGCONT);
    signal(l.0.id(), libc::SIGTERM);
    let status = wait_exit(&mut l, LONG);
    assert_eq!(status.code(), Some(130));
    let _ = wait_exit(&mut actor, LONG);
    let m = metrics(&dir);
    for a in actor_stats(&m, 0) {
        assert!(
            a["finished"] == true || a["crashed"].is_string(),
            "every incarnation says how it ended: {a}"
        );
        assert!(
            a["crashed"].as_str().is_some_and(|c| c.contains("lease")),
            "{a}"
        );
    }
}

#[test]
fn port_0_is_refused_as_a_place_to_listen() {
    let tmp = Scratch::new("port0");
    let dir = tmp.join("run");
    let out = learner(&remote_only(
        "tcp/127.0.0.1:0",
        &dir,
        &["--max-seconds", "5"],
    ));
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("port 0"), "{}", stderr(&out));
    assert!(!Path::new(&dir).exists());
}

#[test]
fn a_resume_past_its_budget_starts_nothing_and_a_resume_keeps_the_earlier_actor_logs() {
    let _s = serial();
    let tmp = Scratch::new("resume-budget");
    let dir = tmp.join("run");
    checkpointed_run(&dir, "3000");
    let before = listing(&dir);
    let metrics_before = std::fs::read(format!("{dir}/metrics.json")).expect("metrics");
    let out = learner(&["train", "--resume", &dir, "--max-env-steps", "2000"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("nothing is left to run"), "{err}");
    assert!(!err.contains("killed"), "{err}");
    assert_eq!(listing(&dir), before, "a refused resume writes nothing");
    assert_eq!(
        std::fs::read(format!("{dir}/metrics.json")).expect("metrics"),
        metrics_before
    );
    let first_log = std::fs::read_to_string(format!("{dir}/actor-0.log")).expect("log");
    assert!(first_log.contains("claimed slot 0"), "{first_log}");
    let out = learner(&[
        "train",
        "--resume",
        &dir,
        "--max-env-steps",
        "5000",
        "--run-id",
        &unique_run_id("resume-logs"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let after = std::fs::read_to_string(format!("{dir}/actor-0.log")).expect("log");
    assert!(
        after.starts_with(&first_log),
        "the first run's actor log is kept whole: {after}"
    );
    let later = &after[first_log.len()..];
    assert!(
        later.starts_with("==== a later learner") && later.contains("claimed slot 0"),
        "the resumed run's actor follows a marker: {later}"
    );
}

#[test]
fn a_resume_over_a_damaged_csv_is_a_usage_error_that_writes_nothing() {
    let _s = serial();
    let tmp = Scratch::new("resume-csv");
    let dir = tmp.join("run");
    checkpointed_run(&dir, "3000");
    for damage in ["delete", "truncate"] {
        let path = format!("{dir}/episodes.csv");
        match damage {
            "delete" => std::fs::remove_file(&path).expect("rm"),
            _ => std::fs::write(&path, "env_step\n").expect("truncate"),
        }
        let before = listing(&dir);
        let out = learner(&["train", "--resume", &dir, "--max-env-steps", "6000"]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{damage}: {err}");
        assert!(err.contains("episodes.csv"), "{err}");
        assert_eq!(
            listing(&dir),
            before,
            "{damage}: a refused resume writes nothing"
        );
    }
}

#[test]
fn a_refused_start_leaves_no_lock_secret_or_directory_behind() {
    let _s = serial();
    let tmp = Scratch::new("refused");
    let run = unique_run_id("live");
    let live = tmp.join("live");
    let mut first = spawn(
        "learner",
        &[
            "train",
            "--max-env-steps",
            "100000000",
            "--max-seconds",
            "60",
            "--no-tensorboard",
            "--run-id",
            &run,
            "--out",
            &live,
        ],
    );
    wait_for_episodes(&mut first, &live, 3, LONG);
    let second = tmp.join("second");
    let out = learner(&["train", "--run-id", &run, "--out", &second]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        !Path::new(&second).exists(),
        "nothing of the refused run is left"
    );
    // A listen port in use, into a directory that was there (and empty) before.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = taken.local_addr().expect("addr").port();
    let empty = tmp.join("empty");
    std::fs::create_dir(&empty).expect("mkdir");
    let (endpoint, run) = (format!("tcp/127.0.0.1:{port}"), unique_run_id("port"));
    let out = learner(&remote_only(&endpoint, &empty, &["--run-id", &run]));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("another learner listening"), "{err}");
    assert_eq!(listing(&empty), vec![], "no .lock, no run-secret: {err}");
    signal(first.0.id(), libc::SIGTERM);
    let _ = wait_exit(&mut first, LONG);
}

#[test]
fn listening_failures_get_the_hint_of_their_cause() {
    let tmp = Scratch::new("hints");
    let dir = tmp.join("run");
    let out = learner(&remote_only("tcp/no-such-host.invalid:7447", &dir, &[]));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(!err.contains("another learner"), "{err}");
    assert_eq!(err.matches('(').count(), err.matches(')').count(), "{err}");
}

#[test]
fn an_external_run_with_no_episodes_has_no_final_return_and_any_env_of_its_sizes_joins() {
    let _s = serial();
    let tmp = Scratch::new("external");
    let dir = tmp.join("none");
    let out = learner(&[
        "train",
        "--env",
        "external",
        "--obs-dim",
        "2",
        "--actions",
        "3",
        "--max-seconds",
        "2",
        "--no-tensorboard",
        "--run-id",
        &unique_run_id("ext0"),
        "--out",
        &dir,
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let m = metrics(&dir);
    assert!(m["final_eval_mean_return"].is_null(), "{m}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("final eval             none"));
    // A Rust actor stepping MountainCar-v0 (2 observations, 3 actions) joins by hand.
    let dir = tmp.join("mountaincar");
    let run = unique_run_id("ext1");
    let mut l = spawn(
        "learner",
        &[
            "train",
            "--env",
            "external",
            "--obs-dim",
            "2",
            "--actions",
            "3",
            "--hidden",
            "64,64",
            "--actor-batch",
            "64",
            "--max-env-steps",
            "5000",
            "--no-tensorboard",
            "--run-id",
            &run,
            "--out",
            &dir,
        ],
    );
    let mut a = spawn(
        "actor",
        &[
            "--run",
            &run,
            "--index",
            "0",
            "--env",
            "mountaincar",
            "--hidden",
            "64,64",
            "--batch-size",
            "64",
            "--connect-timeout",
            "60",
        ],
    );
    let status = wait_exit(&mut l, LONG);
    assert!(status.success(), "{}", stderr_of(&mut l));
    let status = wait_exit(&mut a, LONG);
    let err = stderr_of(&mut a);
    assert!(status.success(), "{err}");
    assert_eq!(metrics(&dir)["env_steps"], 5000);
}

#[test]
fn bad_specs_and_files_are_usage_errors_checked_before_anything_is_made() {
    let tmp = Scratch::new("specs");
    let run = tmp.join("run");
    for (args, needle) in [
        (
            vec!["--schedule", "linear:100,end=0.02,end=0.1"],
            "given twice",
        ),
        (
            vec!["--schedule", "piecewise:0:1,100:0.1"],
            "unknown schedule 'piecewise'",
        ),
        (vec!["--max-seconds", "1e300"], "1e300"),
    ] {
        let mut all = vec!["train", "--out", &run];
        all.extend(&args);
        let out = learner(&all);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle) && err.len() < 400, "{args:?}: {err}");
    }
    // An actor binary that cannot be run is found before the run directory is made.
    let bin = tmp.join("actor");
    std::fs::write(&bin, "not a program").expect("write");
    let out = learner(&["train", "--actor-bin", &bin, "--out", &run]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("not executable"), "{}", stderr(&out));
    assert!(!Path::new(&run).exists());
    // Empty or corrupt study specs.
    for (cmd, file) in [("sweep", "sweep.json"), ("compare-replay", "spec.json")] {
        let d = tmp.join(cmd);
        std::fs::create_dir(&d).expect("mkdir");
        for text in ["", "{ not json"] {
            std::fs::write(format!("{d}/{file}"), text).expect("write");
            let out = learner(&[cmd, "--out", &d]);
            assert_eq!(
                out.status.code(),
                Some(2),
                "{cmd} {text:?}: {}",
                stderr(&out)
            );
        }
    }
    let plot = tmp.join("sweep");
    std::fs::write(format!("{plot}/sweep.json"), "").expect("write");
    let out = learner(&["plot", &plot]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    // A sweep.json with no runs: nothing to plot is said, not an empty table.
    let sweep = tmp.join("empty-sweep");
    let out = learner(&[
        "sweep",
        "--out",
        &sweep,
        "--seeds",
        "1",
        "--max-env-steps",
        "1",
        "--schedule",
        "const:0.1",
        "--replays",
        "none",
        "--no-qlearn",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    for entry in std::fs::read_dir(&sweep).expect("sweep dir") {
        let p = entry.expect("entry").path();
        if p.is_dir() {
            std::fs::remove_dir_all(&p).expect("rm run");
        }
    }
    let out = learner(&["plot", &sweep]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("nothing to plot"), "{}", stderr(&out));
    // tls-certs into a path that is a file.
    let file = tmp.join("a-file");
    std::fs::write(&file, "x").expect("write");
    let out = learner(&["tls-certs", "--out", &file]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("not a directory"), "{}", stderr(&out));
}

/// Why the tests of a small filesystem cannot run here, if they cannot.
fn no_mount_namespace() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root".into());
    }
    let ok = Command::new("unshare")
        .args(["-m", "true"])
        .status()
        .is_ok_and(|s| s.success());
    (!ok).then(|| "unshare -m failed".into())
}

/// Runs `script` under `sh` in a new mount namespace (the mounts it makes vanish with
/// it), with `BIN` naming the workspace's binaries' directory.
fn in_mount_namespace(script: &str) -> Output {
    if let Some(why) = no_mount_namespace() {
        panic!("this test needs root and unshare -m, but {why}");
    }
    let bin = integration_tests::bin("learner");
    let bin = bin.parent().expect("bin dir");
    Command::new("unshare")
        .args(["-m", "--propagation", "private", "sh", "-c", script])
        .env("BIN", bin)
        .output()
        .expect("unshare runs")
}

#[test]
#[ignore = "needs root and unshare -m (scripts/test runs it with the two-namespace tests, where root, ip, tc, nft and unshare are)"]
fn a_run_that_does_not_fit_in_dev_shm_is_refused_before_it_starts() {
    let tmp = Scratch::new("shm");
    let dir = tmp.join("run");
    let out = in_mount_namespace(&format!(
        "mount -t tmpfs -o size=1m tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs -o size=1m tmpfs /tmp/iceoryx2 && \"$BIN/learner\" train --max-env-steps 20000 --no-tensorboard --out {dir}; echo \"exit=$?\""
    ));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), stderr(&out));
    assert!(text.contains("exit=2"), "{text}");
    assert!(text.contains("shared memory full"), "{text}");
    assert!(!Path::new(&dir).exists(), "{text}");
}

#[test]
#[ignore = "needs root and unshare -m (scripts/test runs it with the two-namespace tests, where root, ip, tc, nft and unshare are)"]
fn a_full_disk_leaves_whole_csv_rows_and_no_half_certificate_set() {
    let tmp = Scratch::new("fulldisk");
    let disk = tmp.join("disk");
    std::fs::create_dir(&disk).expect("mkdir");
    let out = in_mount_namespace(&format!(
        "mount -t tmpfs -o size=160k tmpfs {disk} && \
         \"$BIN/learner\" train --engine sync --max-env-steps 100000000 --no-tensorboard --out {disk}/run; echo \"train=$?\"; \
         cp {disk}/run/episodes.csv {tmp}/episodes.csv; \
         rm -rf {disk}/run; head -c 150k /dev/zero > {disk}/filler; \
         \"$BIN/learner\" tls-certs --out {disk}/certs; echo \"certs=$?\"; ls -A {disk}/certs 2>/dev/null | wc -l | sed 's/^/left=/'",
        tmp = tmp.path().display()
    ));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), stderr(&out));
    assert!(
        text.contains("train=1"),
        "the full disk stops the run: {text}"
    );
    let csv = std::fs::read_to_string(tmp.join("episodes.csv")).expect("episodes.csv");
    assert!(
        csv.ends_with('\n'),
        "a torn last row: {:?}",
        &csv[csv.len().saturating_sub(80)..]
    );
    let columns = csv.lines().next().expect("header").split(',').count();
    assert!(
        csv.lines().all(|l| l.split(',').count() == columns),
        "{text}"
    );
    assert!(text.contains("certs=1"), "{text}");
    assert!(
        text.contains("left=0"),
        "a failed set leaves none of its files: {text}"
    );
}
