//! Python actors (`python/dqn_shm`) against the real learner: the wire types both sides
//! name, a Python actor beside a Rust actor, an external env only Python steps, and
//! crashes on either side. The Python comes from `DQN_PY_ACTOR_PYTHON`, else the test
//! venv that `scripts/test` makes (`target/test-venv`, which brings iceoryx2 0.10.0,
//! gymnasium and numpy); without either these tests fail, saying how to make one. The
//! package is imported from `python/` itself, so the code under test is this checkout's.

use dqn_env::EnvId;
use dqn_wire::{BatchHeader, CreditsHeader, SlotCredit, WeightsHeader};
use dqn_wire::{RecordLayout, Records, Transition};
use iceoryx2::prelude::ZeroCopySend;
use integration_tests::{
    KillOnDrop, Scratch, actor_stats, metrics, python, repo, serial, signal, spawn, stderr_of, u,
    unique_run_id, wait_exit, wait_for_episodes, wait_for_line,
};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(180);

/// A Python command with `python/` first on its path.
fn py() -> Command {
    let mut c = Command::new(python("DQN_PY_ACTOR_PYTHON"));
    c.env("PYTHONPATH", repo().join("python"));
    c
}

/// Starts `learner train` on run `run` into `dir` (no TensorBoard files) with `args`.
fn start_learner(run: &str, dir: &str, args: &[&str]) -> KillOnDrop {
    let mut all = vec!["train", "--run-id", run, "--out", dir, "--no-tensorboard"];
    all.extend(args);
    spawn("learner", &all)
}

/// Starts `dqn-shm-actor` with `args`, its stderr written to `log`.
fn python_actor(args: &[&str], log: &str) -> KillOnDrop {
    let log = std::fs::File::create(log).expect("create the actor's log");
    KillOnDrop(
        py().args(["-m", "dqn_shm.cli"])
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("python starts"),
    )
}

/// Starts `dqn-shm-actor` with `args` and `tests/python` on its path too (for the test
/// envs there, e.g. `--env wide_env:Wide8-v0`), its stderr written to `log`.
fn python_actor_with_test_envs(args: &[&str], log: &str) -> KillOnDrop {
    let log = std::fs::File::create(log).expect("create the actor's log");
    let path = std::env::join_paths([repo().join("python"), repo().join("tests/python")])
        .expect("paths join");
    KillOnDrop(
        py().env("PYTHONPATH", path)
            .args(["-m", "dqn_shm.cli"])
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("python starts"),
    )
}

/// Waits for a Python actor (its log in `log`) and then its learner to exit, both
/// successfully (an actor that fails exits at once, while its learner would wait for it),
/// and returns the run's metrics from `dir`; `what` names the case in failures.
fn finish(
    actor: &mut KillOnDrop,
    log: &str,
    learner: &mut KillOnDrop,
    dir: &str,
    what: &str,
) -> serde_json::Value {
    let status = wait_exit(actor, LONG);
    assert!(
        status.success(),
        "{what}: {}",
        std::fs::read_to_string(log).unwrap_or_default()
    );
    assert!(
        wait_exit(learner, LONG).success(),
        "{what}: {}",
        stderr_of(learner)
    );
    metrics(dir)
}

/// Waits until the file `log` has a line containing `needle`, while `child` runs.
fn wait_for_log(child: &mut KillOnDrop, log: &str, needle: &str) {
    let start = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains(needle) {
            return;
        }
        assert!(
            matches!(child.0.try_wait(), Ok(None)),
            "the actor exited without {needle:?}: {text}"
        );
        assert!(
            start.elapsed() < LONG,
            "no {needle:?} within {LONG:?}: {text}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// (size, alignment, iceoryx2 type name) of a wire type.
fn rust_type<T: ZeroCopySend>() -> (usize, usize, &'static str) {
    // SAFETY: type_name only returns the name the derive gave the type.
    let name = unsafe { <T as ZeroCopySend>::type_name() };
    (std::mem::size_of::<T>(), std::mem::align_of::<T>(), name)
}

#[test]
fn the_python_wire_types_are_the_rust_ones() {
    let out = py()
        .args([
            "-c",
            "import json, dqn_shm.wire as w; print(json.dumps({'types': w.layout_table(), 'layout': w.LAYOUT_VERSION, 'max_actors': w.MAX_ACTORS, 'max_actions': w.MAX_ACTIONS, 'max_lanes': w.MAX_LANES, 'codes': w.BUILTIN_CODES, 'external': w.EXTERNAL_CODE, 'kinds': [w.KIND_DATA, w.KIND_CLAIM, w.KIND_LAST], 'records': w.record_table()}))",
        ])
        .output()
        .expect("python starts");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    use std::mem::offset_of;
    let types = [
        (
            rust_type::<BatchHeader>(),
            vec![
                ("layout", offset_of!(BatchHeader, layout)),
                ("kind", offset_of!(BatchHeader, kind)),
                ("actor", offset_of!(BatchHeader, actor)),
                ("generation", offset_of!(BatchHeader, generation)),
                ("node", offset_of!(BatchHeader, node)),
                ("seq", offset_of!(BatchHeader, seq)),
                ("rejected", offset_of!(BatchHeader, rejected)),
                ("policy_version", offset_of!(BatchHeader, policy_version)),
                ("send_time_ns", offset_of!(BatchHeader, send_time_ns)),
                (
                    "weight_staleness_ns",
                    offset_of!(BatchHeader, weight_staleness_ns),
                ),
                ("env_steps", offset_of!(BatchHeader, env_steps)),
                ("epsilon", offset_of!(BatchHeader, epsilon)),
                ("count", offset_of!(BatchHeader, count)),
                ("batch_size", offset_of!(BatchHeader, batch_size)),
                ("num_params", offset_of!(BatchHeader, num_params)),
                ("env", offset_of!(BatchHeader, env)),
                ("obs_dim", offset_of!(BatchHeader, obs_dim)),
                ("num_actions", offset_of!(BatchHeader, num_actions)),
                ("lanes", offset_of!(BatchHeader, lanes)),
                ("head", offset_of!(BatchHeader, head)),
                ("scored", offset_of!(BatchHeader, scored)),
            ],
        ),
        (
            rust_type::<WeightsHeader>(),
            vec![
                ("layout", offset_of!(WeightsHeader, layout)),
                ("stop", offset_of!(WeightsHeader, stop)),
                ("learner_pid", offset_of!(WeightsHeader, learner_pid)),
                ("env", offset_of!(WeightsHeader, env)),
                ("obs_dim", offset_of!(WeightsHeader, obs_dim)),
                ("num_actions", offset_of!(WeightsHeader, num_actions)),
                ("version", offset_of!(WeightsHeader, version)),
                ("updates", offset_of!(WeightsHeader, updates)),
                (
                    "publish_time_ns",
                    offset_of!(WeightsHeader, publish_time_ns),
                ),
            ],
        ),
        (
            rust_type::<CreditsHeader>(),
            vec![
                ("layout", offset_of!(CreditsHeader, layout)),
                ("stop", offset_of!(CreditsHeader, stop)),
                ("learner_pid", offset_of!(CreditsHeader, learner_pid)),
                ("slots", offset_of!(CreditsHeader, slots)),
            ],
        ),
        (
            rust_type::<SlotCredit>(),
            vec![
                ("granted", offset_of!(SlotCredit, granted)),
                ("owner", offset_of!(SlotCredit, owner)),
                ("steps", offset_of!(SlotCredit, steps)),
                ("refused", offset_of!(SlotCredit, refused)),
                ("generation", offset_of!(SlotCredit, generation)),
                ("refusal", offset_of!(SlotCredit, refusal)),
            ],
        ),
    ];
    let py_types = v["types"].as_object().expect("types");
    assert_eq!(py_types.len(), types.len(), "{py_types:?}");
    for ((size, align, name), fields) in types {
        let t = &py_types
            .get(name)
            .unwrap_or_else(|| panic!("Python has no type named {name}: {py_types:?}"));
        assert_eq!(u(&t["size"]) as usize, size, "{name} size");
        assert_eq!(u(&t["align"]) as usize, align, "{name} alignment");
        let py_fields = t["fields"].as_object().expect("fields");
        assert_eq!(
            py_fields.len(),
            fields.len(),
            "{name} fields: {py_fields:?}"
        );
        for (field, offset) in fields {
            assert_eq!(
                py_fields.get(field).map(u),
                Some(offset as u64),
                "{name}.{field}"
            );
        }
    }
    assert_eq!(u(&v["layout"]), u64::from(dqn_wire::LAYOUT_VERSION));
    assert_eq!(u(&v["max_actors"]) as usize, dqn_wire::MAX_ACTORS);
    assert_eq!(
        u(&v["max_actions"]),
        u64::from(dqn_env::MAX_EXTERNAL_ACTIONS)
    );
    assert_eq!(u(&v["max_lanes"]), u64::from(dqn_wire::MAX_LANES));
    for env in EnvId::ALL {
        assert_eq!(
            v["codes"][env.spec().gym_id].as_u64(),
            Some(u64::from(env.code())),
            "{env}"
        );
    }
    let external = EnvId::external(6, 3).expect("fits");
    assert_eq!(u(&v["external"]), u64::from(external.code()));
    use dqn_wire::Kind;
    let kinds: Vec<u64> = [Kind::Data, Kind::Claim, Kind::Last]
        .iter()
        .map(|k| *k as u64)
        .collect();
    assert_eq!(v["kinds"], serde_json::json!(kinds));
    python_records_are_the_rust_ones(&v["records"]);
}

/// The Python side's record layout (`wire.record_table()`) against the Rust records: the
/// stride at each width, and each head field read at Python's offset from the bytes of a
/// record Rust wrote.
fn python_records_are_the_rust_ones(py: &serde_json::Value) {
    assert_eq!(u(&py["max_width"]) as usize, dqn_wire::MAX_OBS_WIDTH);
    let strides = py["strides"].as_object().expect("strides");
    assert!(strides.len() >= 5, "{strides:?}");
    for (dim, bytes) in strides {
        let layout = RecordLayout::new(dim.parse().expect("a width")).expect("fits");
        assert_eq!(u(bytes) as usize, layout.bytes(), "stride at D = {dim}");
    }
    let layout = RecordLayout::new(3).expect("fits");
    let mut r = Records::with_capacity(layout, 1);
    let t = Transition {
        action: 0x0102_0304,
        reward: -2.5,
        terminated: 1,
        truncated: 7,
        steps: 0x0a0b,
        priority: 0.75,
        ..Transition::default()
    };
    r.push_fields(&t, &[11.0, 12.0, 13.0], &[21.0, 22.0, 23.0]);
    let bytes: Vec<u8> = r
        .get(0)
        .words()
        .iter()
        .flat_map(|w| w.to_le_bytes())
        .collect();
    let at = |field: &str| u(&py["head"][field]) as usize;
    let word = |o: usize| [bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]];
    assert_eq!(u32::from_le_bytes(word(at("action"))), t.action);
    assert_eq!(f32::from_le_bytes(word(at("reward"))), t.reward);
    assert_eq!(bytes[at("terminated")], t.terminated);
    assert_eq!(bytes[at("truncated")], t.truncated);
    let steps = at("steps");
    assert_eq!(
        u16::from_le_bytes([bytes[steps], bytes[steps + 1]]),
        t.steps
    );
    assert_eq!(f32::from_le_bytes(word(at("priority"))), t.priority);
    let obs = u(&py["obs"]) as usize;
    assert_eq!(f32::from_le_bytes(word(obs)), 11.0);
    assert_eq!(
        f32::from_le_bytes(word(obs + 3 * 4)),
        21.0,
        "next_obs follows obs"
    );
}

/// The last whole row's env step in `dir/episodes.csv` (0 before the first).
fn env_step_now(dir: &str) -> u64 {
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter(|l| l.split(',').count() >= 6)
        .filter_map(|l| l.split(',').nth(1).and_then(|s| s.parse().ok()))
        .last()
        .unwrap_or(0)
}

#[test]
fn a_python_actor_beside_a_rust_actor_solves_cartpole_and_both_keep_their_share() {
    let _s = serial();
    let tmp = Scratch::new("py-mixed");
    let dir = tmp.join("run");
    let run = unique_run_id("pymix");
    let mut learner = start_learner(&run, &dir, &["--actors", "1", "--max-env-steps", "80000"]);
    // The Python actor joins a run already under way (the case that once starved the
    // others: a joiner's credit history starts at zero).
    wait_for_episodes(&mut learner, &dir, 5, LONG);
    let log = tmp.join("python.log");
    let mut py_actor = python_actor(&["--run", &run, "--index", "1", "--seed", "3"], &log);
    wait_for_log(&mut py_actor, &log, "claimed slot 1");
    let joined_at = env_step_now(&dir);
    assert!(
        wait_exit(&mut learner, LONG).success(),
        "{}",
        stderr_of(&mut learner)
    );
    assert!(wait_exit(&mut py_actor, LONG).success());
    let m = metrics(&dir);
    assert_eq!(m["solved"], true, "{m}");
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["transitions_rejected"], 0);
    assert_eq!(m["batches_unclaimed"], 0);
    assert_eq!(m["batches_bad_header"], 0);
    let (rust, python) = (actor_stats(&m, 0), actor_stats(&m, 1));
    assert_eq!((rust.len(), python.len()), (1, 1), "{m}");
    for a in [&rust[0], &python[0]] {
        assert_eq!(a["batches_sent"], a["batches_received"], "{a}");
        assert_eq!(a["batches_dropped"], 0, "{a}");
        assert_eq!(a["finished"], true, "{a}");
    }
    // Credits go round-robin in turns of 8 and are work-conserving: after the join the
    // Rust actor keeps its share (the bug this guards against handed a joiner every credit
    // until its history caught up), and the joiner gets its turns, at least one of 8
    // batches, however slow it is (the Rust actor's steps before the join are at most
    // `joined_at`).
    let (r, p) = (
        u(&rust[0]["transitions_received"]),
        u(&python[0]["transitions_received"]),
    );
    let after = (r + p).saturating_sub(joined_at);
    let rust_after = r.saturating_sub(joined_at);
    assert!(after > 0, "the run ended as the Python actor joined");
    assert!(
        rust_after as f64 >= 0.25 * after as f64 && p >= 8 * 64,
        "after the join at env step {joined_at}: Rust {rust_after}, Python {p} of {after}"
    );
}

#[test]
fn a_slow_python_actor_does_not_hold_up_a_training_bound_learner() {
    let _s = serial();
    let tmp = Scratch::new("py-slow");
    let dir = tmp.join("run");
    let run = unique_run_id("pyslow");
    let mut learner = start_learner(&run, &dir, &["--actors", "1", "--max-env-steps", "40000"]);
    // 2 ms a step: a batch of 64 takes the slow actor about 130 ms, the Rust actor about
    // 0.1 ms. Round-robin turns alone would have the learner wait on every slow batch of
    // the slow actor's turns; once it has waited 1 ms with nothing to train, the other
    // owner gets a credit too.
    let log = tmp.join("slow.log");
    let script = repo().join("tests/python/slow_actor.py");
    let file = std::fs::File::create(&log).expect("log");
    let mut slow = KillOnDrop(
        py().arg(&script)
            .args([run.as_str(), "1", "0.002"])
            .stdout(Stdio::null())
            .stderr(file)
            .spawn()
            .expect("python starts"),
    );
    wait_for_log(&mut slow, &log, "claimed slot 1");
    assert!(
        wait_exit(&mut learner, LONG).success(),
        "{}",
        stderr_of(&mut learner)
    );
    let status = wait_exit(&mut slow, LONG);
    assert!(
        status.success(),
        "{}",
        std::fs::read_to_string(&log).unwrap_or_default()
    );
    let m = metrics(&dir);
    let (rust, python) = (&actor_stats(&m, 0)[0], &actor_stats(&m, 1)[0]);
    let (r, p) = (
        u(&rust["transitions_received"]),
        u(&python["transitions_received"]),
    );
    assert!(p > 0, "the slow actor delivered nothing: {m}");
    assert!(
        r as f64 >= 0.8 * (r + p) as f64,
        "the fast actor got {r} of {} transitions",
        r + p
    );
    assert!(u(&m["starved_grants"]) > 0, "{m}");
    assert_eq!(
        python["batches_sent"], python["batches_received"],
        "{python}"
    );
    assert_eq!(m["transitions_dropped"], 0);
}

#[test]
fn an_external_env_learns_from_python_actors_stepping_gymnasium_acrobot_in_lanes() {
    let _s = serial();
    let tmp = Scratch::new("py-external");
    let dir = tmp.join("run");
    let run = unique_run_id("pyext");
    let mut learner = start_learner(
        &run,
        &dir,
        &[
            "--env",
            "external",
            "--obs-dim",
            "6",
            "--actions",
            "3",
            "--max-env-steps",
            "60000",
        ],
    );
    // Four Gymnasium Acrobots as one vector env: four episode lanes in each batch.
    let log = tmp.join("python.log");
    let mut py_actor = python_actor(
        &[
            "--run",
            &run,
            "--index",
            "0",
            "--env",
            "Acrobot-v1",
            "--num-envs",
            "4",
            "--schedule",
            "linear:12000,end=0.1",
        ],
        &log,
    );
    let m = finish(&mut py_actor, &log, &mut learner, &dir, "Acrobot");
    assert_eq!(m["evaluation"], "actor_episodes", "{m}");
    assert_eq!(m["solved"], false);
    assert_eq!(m["transitions_dropped"], 0);
    assert_eq!(m["batches_bad_header"], 0);
    let a = &actor_stats(&m, 0)[0];
    assert_eq!(a["batches_sent"], a["batches_received"], "{a}");
    // Each lane's episodes were followed apart: every Acrobot episode is -1 a step but
    // its terminal one, and no longer than its 500-step limit.
    let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes");
    let mut returns = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let ret: f64 = f[2].parse().expect("return");
        let length: f64 = f[3].parse().expect("length");
        assert!(length <= 500.0, "{line}");
        // Shorter than the limit: it reached the goal on its last step (reward 0). At the
        // limit: truncated (-500), or the goal reached on the 500th step itself (-499).
        let terminal = -(length - 1.0);
        if length < 500.0 {
            assert_eq!(ret, terminal, "{line}");
        } else {
            assert!(ret == -length || ret == terminal, "{line}");
        }
        returns.push(ret);
    }
    assert!(returns.len() >= 100, "{} episodes", returns.len());
    // It learned: a random policy almost never swings up within 500 steps (-500). Some
    // 100 consecutive episodes averaged better than -200, most of them reaching the goal
    // well within the limit, and the latest 100 (epsilon 0.1) are still far better than
    // chance. The ipc engine's interleaving is not deterministic, and on a loaded machine
    // DQN's policy can dip late in a run, so the end alone is not the measure.
    let first: f64 = returns[..8].iter().sum::<f64>() / 8.0;
    let best = returns
        .windows(100)
        .map(|w| w.iter().sum::<f64>() / 100.0)
        .fold(f64::MIN, f64::max);
    let last = m["final_eval_mean_return"].as_f64().expect("mean");
    assert!(
        best > -200.0 && last > first + 100.0,
        "first 8 episodes {first:.1}, best 100 {best:.1}, latest 100 {last:.1}"
    );
}

#[test]
fn observations_of_8_128_and_4096_values_travel_from_python_actors_whole() {
    let _s = serial();
    let tmp = Scratch::new("py-wide");
    for dim in ["8", "128", "4096"] {
        let dir = tmp.join(&format!("d{dim}"));
        let run = unique_run_id("pywide");
        let mut learner = start_learner(
            &run,
            &dir,
            &[
                "--env",
                "external",
                "--obs-dim",
                dim,
                "--actions",
                "2",
                "--hidden",
                "32",
                "--n-step",
                "3",
                "--buffer-size",
                "8192",
                "--max-env-steps",
                "4096",
            ],
        );
        let log = tmp.join(&format!("d{dim}.log"));
        let env = format!("wide_env:Wide{dim}-v0");
        let mut actor = python_actor_with_test_envs(
            &[
                "--run",
                &run,
                "--index",
                "0",
                "--env",
                &env,
                "--num-envs",
                "2",
                "--hidden",
                "32",
            ],
            &log,
        );
        let m = finish(&mut actor, &log, &mut learner, &dir, &format!("D = {dim}"));
        assert_eq!(m["transitions_dropped"], 0, "D = {dim}: {m}");
        assert_eq!(m["batches_bad_header"], 0, "D = {dim}: {m}");
        let a = &actor_stats(&m, 0)[0];
        assert_eq!(a["batches_sent"], a["batches_received"], "D = {dim}: {a}");
        assert_eq!(a["transitions_rejected_by_learner"], 0, "D = {dim}: {a}");
        // Every record's head came through at the run's stride: each lane's episodes
        // are the env's 32 steps, every step earning 0 or 1.
        let text = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes");
        let episodes: Vec<(f64, f64)> = text
            .lines()
            .skip(1)
            .map(|line| {
                let f: Vec<&str> = line.split(',').collect();
                (f[2].parse().expect("return"), f[3].parse().expect("length"))
            })
            .collect();
        assert!(
            episodes.len() >= 100,
            "D = {dim}: {} episodes",
            episodes.len()
        );
        for (ret, length) in episodes {
            assert_eq!(length, 32.0, "D = {dim}");
            assert!(
                (0.0..=32.0).contains(&ret) && ret.fract() == 0.0,
                "D = {dim}: {ret}"
            );
        }
    }
}

#[test]
fn lunarlander_v3_runs_its_config_through_python_actors_and_loses_nothing() {
    let _s = serial();
    let tmp = Scratch::new("py-lunar");
    let dir = tmp.join("run");
    let run = unique_run_id("pylunar");
    let config = repo().join("configs/lunarlander-v3.toml");
    let config = config.to_str().expect("a UTF-8 path");
    // The config's own values, a short budget: a smoke test, not a learning test.
    let mut learner = start_learner(
        &run,
        &dir,
        &[
            "--config",
            config,
            "--max-env-steps",
            "4000",
            "--learning-starts",
            "500",
        ],
    );
    let log = tmp.join("lunar.log");
    let mut actor = python_actor(
        &[
            "--run",
            &run,
            "--index",
            "0",
            "--env",
            "LunarLander-v3",
            "--num-envs",
            "4",
            "--hidden",
            "256,256",
            "--schedule",
            "linear:12000,end=0.1",
        ],
        &log,
    );
    let m = finish(&mut actor, &log, &mut learner, &dir, "LunarLander");
    assert_eq!(m["transitions_dropped"], 0, "{m}");
    assert_eq!(m["batches_bad_header"], 0, "{m}");
    assert!(u(&m["updates"]) > 0, "it trained: {m}");
    let a = &actor_stats(&m, 0)[0];
    assert_eq!(a["batches_sent"], a["batches_received"], "{a}");
    assert_eq!(a["transitions_rejected_by_learner"], 0, "{a}");
    let cfg: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{dir}/config.json")).expect("config.json"),
    )
    .expect("JSON");
    assert_eq!(cfg["env"]["external"]["obs_dim"], 8);
    assert_eq!(cfg["hidden"], serde_json::json!([256, 256]));
    let episodes = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes");
    assert!(
        episodes.lines().count() > 5,
        "LunarLander episodes: {episodes}"
    );
}

#[test]
fn a_python_actor_of_another_width_is_refused_naming_both_widths() {
    let _s = serial();
    let tmp = Scratch::new("py-width");
    let dir = tmp.join("run");
    let run = unique_run_id("pywidth");
    let mut learner = start_learner(
        &run,
        &dir,
        &[
            "--env",
            "external",
            "--obs-dim",
            "8",
            "--actions",
            "2",
            "--max-env-steps",
            "100000000",
        ],
    );
    let log = tmp.join("nine.log");
    let mut nine = python_actor_with_test_envs(
        &["--run", &run, "--index", "0", "--env", "wide_env:Wide9-v0"],
        &log,
    );
    let status = wait_exit(&mut nine, LONG);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(!status.success(), "{text}");
    assert!(
        text.contains("with 8 observation values and 2 actions")
            && text.contains("Wide9-v0 with 9 and 2"),
        "{text}"
    );
    signal(learner.0.id(), libc::SIGTERM);
    assert_eq!(wait_exit(&mut learner, LONG).code(), Some(130));
    let m = metrics(&dir);
    assert_eq!(m["batches_bad_header"], 0, "nothing of it was sent: {m}");
    assert_eq!(m["claims_refused"], 0, "it never claimed: {m}");
}

#[test]
fn python_actors_die_interrupted_or_killed_and_a_killed_learner_stops_them_within_2_s() {
    let _s = serial();
    let tmp = Scratch::new("py-crash");
    let dir = tmp.join("run");
    let run = unique_run_id("pycrash");
    let mut learner = start_learner(
        &run,
        &dir,
        &["--actors", "1", "--max-env-steps", "100000000"],
    );
    wait_for_episodes(&mut learner, &dir, 5, LONG);
    let (log1, log2) = (tmp.join("first.log"), tmp.join("second.log"));
    let mut first = python_actor(&["--run", &run, "--index", "1"], &log1);
    wait_for_log(&mut first, &log1, "claimed slot 1");
    signal(first.0.id(), libc::SIGKILL);
    first.0.wait().expect("reap");
    // The learner frees the slot of a hand-joined actor whose node died, as for a Rust
    // actor joined by hand; another takes it.
    wait_for_line(
        &mut learner,
        "actor 1 (joined by hand over iceoryx2) is gone",
        LONG,
    );
    let mut second = python_actor(&["--run", &run, "--index", "1"], &log2);
    wait_for_log(&mut second, &log2, "claimed slot 1");
    // SIGINT: it sends its last message and exits 130, as the Rust actor does.
    std::thread::sleep(Duration::from_millis(300));
    signal(second.0.id(), libc::SIGINT);
    let status = wait_exit(&mut second, LONG);
    let err = std::fs::read_to_string(&log2).expect("the actor's log");
    assert_eq!(status.code(), Some(130), "{status:?}: {err}");
    assert!(
        err.contains("batches sent") && err.contains("stopped by a signal"),
        "{err}"
    );
    let log3 = tmp.join("third.log");
    let mut third = python_actor(&["--run", &run, "--index", "1"], &log3);
    wait_for_log(&mut third, &log3, "claimed slot 1");
    std::thread::sleep(Duration::from_millis(300));
    signal(learner.0.id(), libc::SIGKILL);
    let killed = Instant::now();
    learner.0.wait().expect("reap");
    let status = wait_exit(&mut third, LONG);
    let took = killed.elapsed();
    let err = std::fs::read_to_string(&log3).expect("the actor's log");
    assert_eq!(status.code(), Some(1), "{status:?}: {err}");
    assert!(err.contains("learner gone"), "{err}");
    assert!(
        took <= Duration::from_secs(2),
        "the Python actor took {took:?}"
    );
}

#[test]
fn the_console_entry_refuses_bad_values_with_usage_errors() {
    for (args, says) in [
        (vec!["--run", "a b", "--index", "0"], "run id"),
        (vec!["--run", "r", "--index", "256"], "index 256"),
        (
            vec!["--run", "r", "--index", "0", "--schedule", "exp:2"],
            "out of range",
        ),
        (
            vec!["--run", "r", "--index", "0", "--num-envs", "3"],
            "multiple of the 3 env lanes",
        ),
        (
            vec!["--run", "r", "--index", "0", "--env", "Pendulum-v1"],
            "action space Box(-2.0, 2.0, (1,), float32) is not supported",
        ),
        (
            vec!["--run", "r", "--index", "0", "--env", "NoSuchEnv-v9"],
            "--env NoSuchEnv-v9",
        ),
        // Refused by the parser, before any slot is claimed (numpy took -1 as a seed
        // only after the claim).
        (
            vec!["--run", "r", "--index", "0", "--seed", "-1"],
            "--seed: -1 is not in [0, 18446744073709551615]",
        ),
        (
            vec![
                "--run",
                "r",
                "--index",
                "0",
                "--seed",
                "18446744073709551616",
            ],
            "--seed",
        ),
        (
            vec!["--run", "r", "--index", "0", "--connect-timeout", "nan"],
            "--connect-timeout",
        ),
    ] {
        let out = py()
            .args(["-m", "dqn_shm.cli"])
            .args(&args)
            .output()
            .expect("python starts");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

#[test]
fn a_python_actor_takes_any_box_and_discrete_actions_and_refuses_the_rest_by_name() {
    let out = py()
        .arg(repo().join("tests/python/spaces.py"))
        .output()
        .expect("python starts");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: std::collections::HashMap<&str, &str> =
        text.lines().filter_map(|l| l.split_once(": ")).collect();
    // Any shape and dtype of Box is flattened to f32; 2 to 256 actions.
    assert_eq!(lines.get("int-grid"), Some(&"taken 6 4"), "{text}");
    assert_eq!(lines.get("f64-column"), Some(&"taken 5 256"), "{text}");
    assert_eq!(lines.get("widest"), Some(&"taken 4096 2"), "{text}");
    for (case, values) in [("too-wide", 4097), ("empty", 0)] {
        assert_eq!(
            lines.get(case).copied(),
            Some(format!("refused: the env's observations have {values} values; a transition carries 1 to 4096").as_str()),
            "{text}"
        );
    }
    for refused in [
        "dict",
        "tuple",
        "bool-box",
        "multi-discrete",
        "continuous",
        "one-action",
        "257-actions",
        "offset-actions",
    ] {
        let line = lines.get(refused).copied().unwrap_or_default();
        assert!(line.starts_with("refused: "), "{refused}: {text}");
        assert!(
            line.contains("this actor takes a Box observation")
                && line.contains("Discrete(n) actions from 0, 2 <= n <= 256"),
            "{refused} names what is supported: {line}"
        );
    }
}
