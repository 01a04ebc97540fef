//! Every run's TensorBoard log, read back with TensorBoard's own reader
//! (`EventAccumulator`, through `tests/python/read_tensorboard.py`) and checked against
//! the run's CSVs. The Python comes from `DQN_TB_PYTHON`, else the test venv that
//! `scripts/test` makes (`target/test-venv`, with tensorboard); without either it fails,
//! saying how to make one.

use integration_tests::{Scratch, learner, ok, python, spawn};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// Every scalar of the run in `dir`: tag -> [(step, value)].
fn scalars(dir: &str) -> serde_json::Map<String, serde_json::Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_tensorboard.py");
    let out = Command::new(python("DQN_TB_PYTHON"))
        .arg(script)
        .arg(dir)
        .output()
        .expect("python starts");
    ok(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    v.as_object().expect("an object").clone()
}

fn series(s: &serde_json::Map<String, serde_json::Value>, tag: &str) -> Vec<(u64, f64)> {
    s.get(tag)
        .unwrap_or_else(|| panic!("no tag {tag} in {:?}", s.keys().collect::<Vec<_>>()))
        .as_array()
        .expect("a list")
        .iter()
        .map(|p| (p[0].as_u64().expect("step"), p[1].as_f64().expect("value")))
        .collect()
}

/// Rows of a CSV as columns `cols`, parsed as f64.
fn csv(path: &str, cols: &[&str]) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).expect("csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let at: Vec<usize> = cols
        .iter()
        .map(|c| header.iter().position(|h| h == c).expect("column"))
        .collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            at.iter().map(|&i| f[i].parse().expect("number")).collect()
        })
        .collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * b.abs().max(1.0)
}

#[test]
fn a_runs_tensorboard_log_matches_its_csvs() {
    let tmp = Scratch::new("tensorboard");
    let dir = tmp.join("run");
    ok(&learner(&[
        "train",
        "--env",
        "acrobot",
        "--engine",
        "ipc",
        "--actors",
        "1",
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
        "--out",
        &dir,
    ]));
    let s = scalars(&dir);
    let episodes = csv(
        &format!("{dir}/episodes.csv"),
        &["env_step", "return", "length", "epsilon"],
    );
    assert!(!episodes.is_empty());
    for (col, tag) in [
        (1, "charts/episodic_return"),
        (2, "charts/episodic_length"),
        (3, "charts/epsilon"),
    ] {
        let logged = series(&s, tag);
        assert_eq!(logged.len(), episodes.len(), "{tag}");
        for ((step, v), row) in logged.iter().zip(&episodes) {
            assert_eq!(*step as f64, row[0], "{tag}");
            assert!(close(*v, row[col]), "{tag}: {v} against {}", row[col]);
        }
    }
    let evals = csv(&format!("{dir}/evals.csv"), &["env_step", "mean_return"]);
    let logged = series(&s, "eval/episodic_return");
    assert_eq!(logged.len(), evals.len());
    for ((step, v), row) in logged.iter().zip(&evals) {
        assert_eq!(*step as f64, row[0]);
        assert!(close(*v, row[1]), "{v} against {}", row[1]);
    }
    let losses = series(&s, "losses/td_loss");
    assert!(!losses.is_empty() && losses.iter().all(|(_, v)| v.is_finite()));
    for tag in [
        "losses/grad_norm",
        "perf/train_step_us_p50",
        "perf/replay_sample_us_p99",
        "ipc/batch_transit_us_p50",
        "ipc/batch_transit_us_p99",
        "ipc/weight_staleness_us_p50",
        "ipc/policy_lag_p50",
        "ipc/policy_lag_p99",
        "actors/0/env_steps_per_s",
    ] {
        assert!(!series(&s, tag).is_empty(), "{tag}");
    }
}

#[test]
fn no_tensorboard_writes_no_event_file() {
    let tmp = Scratch::new("no-tensorboard");
    let dir = tmp.join("run");
    ok(&learner(&[
        "train",
        "--engine",
        "sync",
        "--max-env-steps",
        "1000",
        "--eval-every",
        "1000",
        "--eval-episodes",
        "1",
        "--final-eval-episodes",
        "1",
        "--no-tensorboard",
        "--out",
        &dir,
    ]));
    let events = std::fs::read_dir(&dir)
        .expect("run dir")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.file_name().to_string_lossy().contains("tfevents"))
        })
        .count();
    assert_eq!(events, 0);
}

#[test]
fn a_run_resumed_after_a_crash_logs_each_episode_once() {
    let tmp = Scratch::new("tensorboard-resume");
    let dir = tmp.join("run");
    let args = [
        "train",
        "--engine",
        "sync",
        "--max-env-steps",
        "1000000",
        "--eval-every",
        "500",
        "--eval-episodes",
        "1",
        "--final-eval-episodes",
        "1",
        "--checkpoint-every",
        "5000",
        "--out",
        &dir,
    ];
    // Killed some time after its first checkpoint: the event file holds steps past it.
    let mut run = spawn("learner", &args);
    let checkpoint = format!("{dir}/checkpoint.safetensors");
    let start = Instant::now();
    while !Path::new(&checkpoint).exists() {
        assert!(start.elapsed() < Duration::from_secs(120), "no checkpoint");
        assert!(matches!(run.0.try_wait(), Ok(None)), "the run ended early");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    run.0.kill().expect("kill -9");
    run.0.wait().expect("reap");
    ok(&learner(&[
        "train",
        "--resume",
        &dir,
        "--max-env-steps",
        "12000",
    ]));
    let s = scalars(&dir);
    let episodes = csv(&format!("{dir}/episodes.csv"), &["env_step", "return"]);
    let logged = series(&s, "charts/episodic_return");
    let steps: Vec<f64> = logged.iter().map(|(step, _)| *step as f64).collect();
    let expected: Vec<f64> = episodes.iter().map(|r| r[0]).collect();
    assert_eq!(
        steps, expected,
        "each episode once, in order, as in episodes.csv"
    );
    // The evaluation at the checkpoint's step came before the checkpoint: kept once.
    let evals = csv(&format!("{dir}/evals.csv"), &["env_step"]);
    let logged: Vec<f64> = series(&s, "eval/episodic_return")
        .iter()
        .map(|(step, _)| *step as f64)
        .collect();
    let expected: Vec<f64> = evals.iter().map(|r| r[0]).collect();
    assert!(
        expected.contains(&5000.0),
        "an evaluation at the checkpoint"
    );
    assert_eq!(logged, expected, "each evaluation once, as in evals.csv");
}
