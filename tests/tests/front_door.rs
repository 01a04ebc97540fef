//! What a newcomer meets first, on the real binaries: `learner evaluate`, progress where
//! stderr is not a terminal, `--print-config`, the summary in words, readable run
//! directory names, `--wait-for-actors`, the connect line of a listening learner, and
//! the presets as files with `train --config`.

use integration_tests::{
    KillOnDrop, Scratch, bin, free_endpoint, learner, metrics, ok, spawn, stderr_of, unique_run_id,
    wait_exit, wait_for_line,
};
use std::process::{Command, Output};
use std::time::Duration;

const LONG: Duration = Duration::from_secs(300);

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[track_caller]
fn usage_error(out: &Output, needle: &str) {
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "{needle:?} not in: {err}");
}

/// A short sync run of CartPole into `dir` that checkpoints at its end.
fn short_run(dir: &str) {
    ok(&learner(&[
        "train",
        "--engine",
        "sync",
        "--seed",
        "5",
        "--max-env-steps",
        "4000",
        "--learning-starts",
        "500",
        "--eval-every",
        "1000",
        "--eval-episodes",
        "2",
        "--final-eval-episodes",
        "10",
        "--checkpoint-every",
        "4000",
        "--out",
        dir,
    ]));
}

/// The returns column of an evaluation CSV.
fn returns(csv: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(csv).expect("csv");
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("episode,return,length"));
    lines
        .enumerate()
        .map(|(k, l)| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 3, "{l}");
            assert_eq!(f[0], k.to_string());
            assert!(f[2].parse::<u32>().expect("length") >= 1);
            f[1].parse().expect("return")
        })
        .collect()
}

#[test]
fn evaluate_plays_a_runs_last_network_as_its_final_evaluation() {
    let tmp = Scratch::new("evaluate");
    let dir = tmp.join("run");
    short_run(&dir);
    let csv = tmp.join("last.csv");
    let out = learner(&[
        "evaluate",
        &dir,
        "--policy",
        "last",
        "--episodes",
        "10",
        "--csv",
        &csv,
    ]);
    ok(&out);
    let stdout = text(&out.stdout);
    assert!(stdout.contains("on CartPole-v1, seed 5"), "{stdout}");
    assert!(
        stdout.contains("mean return") && stdout.contains("+-"),
        "{stdout}"
    );
    let r = returns(&csv);
    assert_eq!(r.len(), 10);
    let mean = r.iter().sum::<f64>() / 10.0;
    let m = metrics(&dir);
    let final_mean = m["final_eval_mean_return"].as_f64().expect("final eval");
    assert!(
        (mean - final_mean).abs() < 1e-9,
        "the run's final evaluation again: {mean} against {final_mean}"
    );
    // The best network, from the directory and as a lone file (its env from its sizes).
    ok(&learner(&["evaluate", &dir, "--episodes", "3"]));
    let lone = tmp.join("policy.safetensors");
    std::fs::copy(format!("{dir}/best.safetensors"), &lone).expect("copy");
    let out = learner(&["evaluate", &lone, "--episodes", "3", "--seed", "1"]);
    ok(&out);
    assert!(text(&out.stdout).contains("on CartPole-v1, seed 1"));
    // What it refuses, with exit 2.
    usage_error(
        &learner(&["evaluate", &lone, "--env", "acrobot"]),
        "takes 4 observations and gives 2 actions; Acrobot-v1 has 6 and 3",
    );
    usage_error(
        &learner(&["evaluate", &dir, "--policy", "last", "--csv", &csv]),
        "exists; give --overwrite",
    );
    ok(&learner(&[
        "evaluate",
        &dir,
        "--episodes",
        "2",
        "--csv",
        &csv,
        "--overwrite",
    ]));
    assert_eq!(returns(&csv).len(), 2);
    usage_error(
        &learner(&["evaluate", &dir, "--episodes", "0"]),
        "--episodes",
    );
    usage_error(
        &learner(&["evaluate", &tmp.join("nothing-here")]),
        "nothing-here",
    );
    let junk = tmp.join("junk.safetensors");
    std::fs::write(&junk, b"not a safetensors file at all").expect("write");
    usage_error(&learner(&["evaluate", &junk]), "junk.safetensors");
    let empty = tmp.join("empty");
    std::fs::create_dir(&empty).expect("mkdir");
    usage_error(&learner(&["evaluate", &empty]), "no best.safetensors");
}

/// `learner train` of a short sync run with `extra`, its stderr piped (not a terminal).
fn piped_run(dir: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--engine",
        "sync",
        "--max-env-steps",
        "20000",
        "--out",
        dir,
    ];
    args.extend(extra);
    learner(&args)
}

#[test]
fn progress_comes_as_plain_lines_when_stderr_is_not_a_terminal() {
    let tmp = Scratch::new("progress-lines");
    let out = piped_run(&tmp.join("a"), &["--progress-every", "0.1"]);
    ok(&out);
    let err = text(&out.stderr);
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("learner: ") && l.contains("env steps "))
        .collect();
    assert!(!lines.is_empty(), "no progress line: {err}");
    for l in &lines {
        assert!(
            l.contains("/20000 (") && l.contains("episodes ") && l.contains("epsilon "),
            "{l}"
        );
    }
    let out = piped_run(&tmp.join("b"), &["--progress-every", "0.1", "--quiet"]);
    usage_error(&out, "--quiet");
    let out = piped_run(&tmp.join("c"), &["--quiet"]);
    ok(&out);
    assert!(
        !text(&out.stderr).contains("env steps "),
        "{}",
        text(&out.stderr)
    );
    usage_error(
        &piped_run(&tmp.join("d"), &["--progress-every", "0"]),
        "--progress-every",
    );
}

#[test]
fn print_config_shows_the_resolved_values_and_runs_nothing() {
    let tmp = Scratch::new("print-config");
    let dir = tmp.join("run");
    let out = learner(&[
        "train",
        "--env",
        "acrobot",
        "--replay",
        "per",
        "--learning-rate",
        "0.00125",
        "--print-config",
        "--out",
        &dir,
    ]);
    ok(&out);
    let c: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(c["replay"], "per");
    assert_eq!(c["env"], "acrobot");
    assert_eq!(c["preset"], "default");
    assert!((c["learning_rate"].as_f64().expect("lr") - 0.00125).abs() < 1e-6);
    assert!(c["max_env_steps"].as_u64().is_some());
    assert!(c["ipc"]["actors"].as_u64().is_some());
    assert!(!std::path::Path::new(&dir).exists(), "nothing written");
    // A flag's value a config refuses is refused before printing.
    usage_error(
        &learner(&["train", "--gamma", "2", "--print-config"]),
        "--gamma",
    );
    let help = text(&learner(&["train", "--help"]).stdout);
    assert!(help.contains("the preset's value for the env"), "{help}");
}

/// The JSON `learner train ... --print-config` prints.
fn printed_config(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["train"];
    all.extend_from_slice(args);
    all.push("--print-config");
    let out = learner(&all);
    ok(&out);
    serde_json::from_slice(&out.stdout).expect("JSON")
}

#[test]
fn every_preset_is_a_file_that_runs_as_a_config_as_the_preset_does() {
    let listed = text(&learner(&["presets"]).stdout);
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../learner/presets");
    let tmp = Scratch::new("presets");
    for (preset, env) in [
        ("default", "cartpole"),
        ("default", "acrobot"),
        ("default", "mountaincar"),
        ("paper", "acrobot"),
        ("zoo", "cartpole"),
        ("zoo", "acrobot"),
        ("zoo", "mountaincar"),
    ] {
        let shown = learner(&["presets", "show", preset, "--env", env]);
        ok(&shown);
        let shown = text(&shown.stdout);
        let name = if preset == "paper" {
            "paper.toml".to_string()
        } else {
            format!("{preset}-{env}.toml")
        };
        assert!(listed.contains(&name), "{name} not listed: {listed}");
        let file = std::fs::read_to_string(repo.join(&name)).expect("preset file");
        assert!(shown.contains(file.trim_end()), "{name}: shown is the file");
        // The file, given as a config with its env and preset named in it, resolves to
        // exactly what the preset does.
        let mine = tmp.join(&format!("{preset}-{env}.toml"));
        std::fs::write(
            &mine,
            format!("preset = \"{preset}\"\nenv = \"{env}\"\n{file}"),
        )
        .expect("write");
        assert_eq!(
            printed_config(&["--config", &mine]),
            printed_config(&["--preset", preset, "--env", env]),
            "{name}"
        );
    }
    usage_error(&learner(&["presets", "show", "fast"]), "fast");
}

#[test]
fn a_config_file_is_laid_over_the_preset_and_flags_override_it() {
    let tmp = Scratch::new("config-file");
    let mine = tmp.join("mine.toml");
    std::fs::write(
        &mine,
        "env = \"acrobot\"\nreplay = \"per\"\nseed = 3\nmax_env_steps = 12_345\n\n[ipc]\nactors = 1\n",
    )
    .expect("write");
    let c = printed_config(&["--config", &mine, "--seed", "9"]);
    assert_eq!(c["env"], "acrobot");
    assert_eq!(c["replay"], "per");
    assert_eq!(c["seed"], 9, "the flag beats the file");
    assert_eq!(c["max_env_steps"], 12_345);
    assert_eq!(c["ipc"]["actors"], 1);
    let acrobot = printed_config(&["--env", "acrobot"]);
    assert_eq!(
        c["learning_rate"], acrobot["learning_rate"],
        "the rest is the preset's"
    );
    // The file's env gives way to the flag's, and the preset is that env's.
    let c = printed_config(&["--config", &mine, "--env", "mountaincar"]);
    assert_eq!(c["env"], "mountaincar");
    assert_eq!(
        c["gamma"],
        printed_config(&["--env", "mountaincar"])["gamma"]
    );
    for (text_of, needle) in [
        ("[ipc]\nactorz = 2\n", "unknown key 'ipc.actorz'"),
        ("batch_size = \"large\"\n", "batch_size: "),
        ("gamma = 2.0\n", "gamma"),
        ("seed = \n", "not TOML"),
    ] {
        std::fs::write(&mine, text_of).expect("write");
        usage_error(
            &learner(&["train", "--config", &mine, "--print-config"]),
            needle,
        );
    }
    usage_error(
        &learner(&[
            "train",
            "--config",
            &tmp.join("absent.toml"),
            "--print-config",
        ]),
        "absent.toml",
    );
}

#[test]
fn the_summary_speaks_words_and_default_run_directories_read_well() {
    let tmp = Scratch::new("summary-words");
    let run = || {
        let out = Command::new(bin("learner"))
            .current_dir(tmp.path())
            .args([
                "train",
                "--engine",
                "sync",
                "--seed",
                "3",
                "--max-env-steps",
                "2000",
                "--eval-every",
                "1000",
                "--eval-episodes",
                "2",
                "--final-eval-episodes",
                "3",
            ])
            .output()
            .expect("learner starts");
        ok(&out);
        text(&out.stdout)
    };
    let (first, second) = (run(), run());
    assert!(
        first.contains("DQN on CartPole-v1: sync engine, uniform replay")
            && first.contains("default preset, seed 3"),
        "{first}"
    );
    assert!(
        first.contains("stopped because        its env-step or episode budget was spent"),
        "{first}"
    );
    assert!(
        first.contains(
            "solved                 no (some periodic evaluation, 2 greedy episodes every 1000 env steps, reached a mean of 475)"
        ),
        "{first}"
    );
    assert!(
        first.contains("mean return over 3 greedy episodes (below 475)"),
        "{first}"
    );
    for debug in ["Uniform", "Default", "Budget"] {
        assert!(!first.contains(debug), "{debug}: {first}");
    }
    let mut names: Vec<String> = std::fs::read_dir(tmp.path().join("runs"))
        .expect("runs/")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 2, "two runs, two directories: {names:?}");
    for name in &names {
        let stamp = name
            .strip_prefix("cartpole-sync-uniform-seed3-")
            .unwrap_or_else(|| panic!("{name}"));
        let (date, time) = (&stamp[..8], &stamp[9..15]);
        assert!(
            date.starts_with("20") && date.chars().all(|c| c.is_ascii_digit()),
            "{name}"
        );
        assert!(time.chars().all(|c| c.is_ascii_digit()), "{name}");
        assert!(first.contains(name.as_str()) || second.contains(name.as_str()));
    }
}

#[test]
fn wait_for_actors_holds_the_clock_until_they_have_joined() {
    let tmp = Scratch::new("wait-for-actors");
    let run = unique_run_id("wait");
    let dir = tmp.join("run");
    let mut l = spawn(
        "learner",
        &[
            "train",
            "--actors",
            "0",
            "--run-id",
            &run,
            "--wait-for-actors",
            "1",
            "--max-seconds",
            "2",
            "--max-env-steps",
            "100000000",
            "--out",
            &dir,
        ],
    );
    // Well past the time budget before the actor comes: the clock stood still.
    std::thread::sleep(Duration::from_secs(5));
    assert!(
        matches!(l.0.try_wait(), Ok(None)),
        "the learner stopped before any actor joined: {}",
        stderr_of(&mut l)
    );
    let actor = KillOnDrop(
        Command::new(bin("actor"))
            .args(["--run", &run, "--index", "0", "--seed", "1"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("actor starts"),
    );
    let status = wait_exit(&mut l, LONG);
    let err = stderr_of(&mut l);
    assert!(status.success(), "{err}");
    assert!(err.contains("1 actors hold a slot after"), "{err}");
    drop(actor);
    let m = metrics(&dir);
    assert_eq!(m["stop_reason"], "time_limit");
    assert!(m["env_steps"].as_u64().expect("steps") > 0);
    let wall = m["wall_seconds"].as_f64().expect("wall");
    assert!(wall < 4.5, "the wait is not run time: {wall} s");

    // Too few actors within --wait-timeout: the run fails, saying so.
    let out = learner(&[
        "train",
        "--actors",
        "1",
        "--wait-for-actors",
        "2",
        "--wait-timeout",
        "2",
        "--max-env-steps",
        "100000000",
        "--out",
        &tmp.join("short"),
    ]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("of the 2 actors --wait-for-actors asks for"),
        "{err}"
    );
    usage_error(
        &learner(&["train", "--wait-for-actors", "1000", "--print-config"]),
        "--wait-for-actors",
    );
}

#[test]
fn a_learner_on_every_interface_prints_an_address_and_secret_that_work_elsewhere() {
    let tmp = Scratch::new("connect-line");
    let endpoint = free_endpoint("tcp").replace("127.0.0.1", "0.0.0.0");
    let mut l = KillOnDrop(
        Command::new(bin("learner"))
            .current_dir(tmp.path())
            .args([
                "train",
                "--actors",
                "1",
                "--remote-actors",
                "1",
                "--listen",
                &endpoint,
                "--max-env-steps",
                "100000000",
                "--max-seconds",
                "60",
                "--out",
                "run",
            ])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("learner starts"),
    );
    let line = wait_for_line(&mut l, "listening on", LONG);
    let port = endpoint.rsplit(':').next().expect("port");
    let connect = line
        .split("--connect ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .unwrap_or_else(|| panic!("{line}"));
    assert!(
        connect.starts_with("tcp/") && connect.ends_with(&format!(":{port}")),
        "{line}"
    );
    assert!(
        !connect.contains("0.0.0.0") && !connect.contains("127.0.0.1"),
        "{line}"
    );
    let secret = line
        .split("--run-secret-file ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .unwrap_or_else(|| panic!("{line}"));
    assert!(secret.starts_with('/'), "an absolute path: {line}");
    assert!(std::path::Path::new(secret).is_file(), "{line}");
    integration_tests::interrupt(l.0.id());
    wait_exit(&mut l, LONG);
}
