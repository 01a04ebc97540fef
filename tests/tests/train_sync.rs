//! `learner train --engine sync`, run as a real process.

use integration_tests::{Scratch, episodes_without_wall, learner};

fn train(out: &str, replay: &str, seed: &str) -> std::process::Output {
    learner(&[
        "train",
        "--engine",
        "sync",
        "--replay",
        replay,
        "--seed",
        seed,
        "--max-env-steps",
        "3000",
        "--learning-starts",
        "500",
        "--eval-every",
        "1000",
        "--eval-episodes",
        "3",
        "--final-eval-episodes",
        "5",
        "--out",
        out,
    ])
}

#[test]
fn same_seed_gives_identical_episodes() {
    let tmp = Scratch::new("determinism");
    for replay in ["per", "uniform", "none"] {
        let (a, b, c) = (
            tmp.join(&format!("{replay}-a")),
            tmp.join(&format!("{replay}-b")),
            tmp.join(&format!("{replay}-c")),
        );
        for (dir, seed) in [(&a, "7"), (&b, "7"), (&c, "8")] {
            let out = train(dir, replay, seed);
            integration_tests::ok(&out);
        }
        let ea = episodes_without_wall(&a);
        assert!(ea.len() > 10, "{replay}: too few episodes to compare");
        assert_eq!(
            ea,
            episodes_without_wall(&b),
            "{replay}: same seed, different episodes"
        );
        assert_ne!(
            ea,
            episodes_without_wall(&c),
            "{replay}: different seeds, same episodes"
        );
        let evals_a = std::fs::read_to_string(format!("{a}/evals.csv")).expect("evals.csv");
        assert_eq!(evals_a.lines().count(), 4, "3 evaluations and a header");
    }
}

#[test]
fn a_seeded_run_learns_the_same_on_any_number_of_learner_threads() {
    let tmp = Scratch::new("threads");
    let run = |threads: &str| {
        let dir = tmp.join(&format!("threads-{threads}"));
        let out = learner(&[
            "train",
            "--engine",
            "sync",
            "--replay",
            "per",
            "--seed",
            "5",
            "--hidden",
            "64,64",
            "--max-env-steps",
            "2500",
            "--learning-starts",
            "300",
            "--eval-every",
            "1000",
            "--eval-episodes",
            "2",
            "--final-eval-episodes",
            "3",
            "--learner-threads",
            threads,
            "--out",
            &dir,
        ]);
        integration_tests::ok(&out);
        let config: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(format!("{dir}/config.json")).expect("config"),
        )
        .expect("valid JSON");
        assert_eq!(
            config["learner_threads"],
            threads.parse::<u64>().expect("count")
        );
        let metrics: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(format!("{dir}/metrics.json")).expect("metrics"),
        )
        .expect("valid JSON");
        (
            episodes_without_wall(&dir),
            metrics["final_eval_mean_return"].clone(),
            metrics["updates"].clone(),
        )
    };
    let one = run("1");
    assert!(one.0.len() > 10, "too few episodes to compare");
    assert!(one.2.as_u64().expect("updates") > 300);
    for threads in ["2", "3"] {
        assert_eq!(run(threads), one, "{threads} threads learned differently");
    }
}

#[test]
fn metrics_json_has_every_field() {
    let tmp = Scratch::new("metrics");
    let dir = tmp.join("run");
    let out = train(&dir, "per", "1");
    integration_tests::ok(&out);
    let text = std::fs::read_to_string(format!("{dir}/metrics.json")).expect("metrics.json");
    let m: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
    for key in [
        "solved",
        "env_steps",
        "updates",
        "wall_seconds",
        "env_steps_to_solve",
        "seconds_to_solve",
        "final_eval_mean_return",
        "updates_per_second",
        "env_steps_per_second",
    ] {
        assert!(m.get(key).is_some(), "metrics.json lacks {key}");
    }
    assert_eq!(m["env_steps"], 3000);
    assert_eq!(
        m["evaluation"], "greedy",
        "a built-in env is evaluated greedily"
    );
    assert!(m["updates"].as_u64().expect("updates") > 0);
    for hist in ["train_step", "replay_sample", "replay_update"] {
        for p in ["p50", "p90", "p99", "p999", "max"] {
            assert!(
                m[hist][p].as_f64().is_some(),
                "metrics.json lacks {hist}.{p}"
            );
        }
        assert!(
            m[hist]["count"].as_u64().expect("count") > 0,
            "{hist} recorded nothing"
        );
    }
    let config: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{dir}/config.json")).expect("config"),
    )
    .expect("valid JSON");
    assert_eq!(config["replay"], "per");
    assert_eq!(config["seed"], 1);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("final eval") && stdout.contains("train_step"),
        "{stdout}"
    );
}

#[test]
fn bad_input_exits_2_with_a_clear_message() {
    let tmp = Scratch::new("badinput");
    let out_dir = tmp.join("never");
    for (args, needle) in [
        (vec!["--schedule", "cosine:3"], "unknown schedule"),
        (
            vec!["--batch-size", "100", "--buffer-size", "10"],
            "--batch-size",
        ),
        (vec!["--gradient-steps", "0"], "--gradient-steps"),
        (vec!["--hidden", "64,0"], "--hidden"),
        (vec!["--per-alpha", "3"], "alpha"),
        (vec!["--preset", "nope"], "invalid value"),
        (vec!["--replay", "fancy"], "invalid value"),
        (vec!["--learning-rate", "-1"], "--learning-rate"),
        (vec!["--buffer-size", "0"], "--buffer-size"),
        (vec!["--checkpoint-every", "0"], "--checkpoint-every"),
        (vec!["--max-episodes", "0"], "--max-episodes"),
        (vec!["--actors", "255"], "--actors"),
        (vec!["--max-seconds", "nan"], "--max-seconds"),
        (vec!["--gamma", "1.5"], "--gamma"),
        (vec!["--tau", "0"], "--tau"),
        (vec!["--n-step", "0"], "--n-step"),
        (vec!["--n-step", "11"], "--n-step 11 must be <= 10"),
        (
            vec!["--envs-per-actor", "3"],
            "--actor-batch 64 must be a multiple of --envs-per-actor 3",
        ),
    ] {
        let mut full = vec!["train", "--out", out_dir.as_str()];
        full.extend(args.iter().copied());
        let out = learner(&full);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    assert!(
        !std::path::Path::new(&out_dir).exists(),
        "no run directory for refused input"
    );
}

#[test]
fn qlearn_writes_its_csv_and_summary() {
    let tmp = Scratch::new("qlearn");
    let dir = tmp.join("run");
    let out = learner(&[
        "qlearn",
        "--episodes",
        "200",
        "--schedule",
        "exp:0.999",
        "--seed",
        "0",
        "--out",
        &dir,
    ]);
    integration_tests::ok(&out);
    let csv = std::fs::read_to_string(format!("{dir}/episodes.csv")).expect("episodes.csv");
    assert_eq!(csv.lines().next(), Some("episode,return,length,epsilon"));
    assert_eq!(csv.lines().count(), 201);
    assert!(String::from_utf8_lossy(&out.stdout).contains("final mean return/100"));
}

/// The rows of `dir/evals.csv` as maps from column to value.
fn eval_rows(dir: &str) -> Vec<std::collections::HashMap<String, f64>> {
    let text = std::fs::read_to_string(format!("{dir}/evals.csv")).expect("evals.csv");
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_string)
        .collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(|v| v.parse::<f64>().expect("number")))
                .collect()
        })
        .collect()
}

#[test]
fn the_learning_rate_drops_at_the_first_solve_and_not_before() {
    let tmp = Scratch::new("solved-lr");
    let run = |scale: &str| {
        let dir = tmp.join(scale);
        let out = learner(&[
            "train",
            "--engine",
            "sync",
            "--seed",
            "102",
            "--max-env-steps",
            "30000",
            "--final-eval-episodes",
            "1",
            "--solved-lr-scale",
            scale,
            "--out",
            &dir,
        ]);
        integration_tests::ok(&out);
        dir
    };
    let (scaled, kept) = (run("0.1"), run("1"));
    let m = integration_tests::metrics(&scaled);
    let solved_at = m["env_steps_to_solve"]
        .as_u64()
        .expect("seed 102 solves within 30k env steps");
    let env_step = |row: &String| -> u64 {
        row.split(',')
            .nth(1)
            .and_then(|f| f.parse().ok())
            .unwrap_or(0)
    };
    let (a, b) = (episodes_without_wall(&scaled), episodes_without_wall(&kept));
    let before = |rows: &[String]| -> Vec<String> {
        rows.iter()
            .filter(|r| env_step(r) <= solved_at)
            .cloned()
            .collect()
    };
    assert!(before(&a).len() > 10);
    assert!(before(&a) == before(&b), "identical until the first solve");
    assert!(a != b, "a tenth of the step after it changes the run");
}

#[test]
fn the_best_evaluation_is_kept_and_staying_solved_is_measured() {
    let tmp = Scratch::new("best");
    let dir = tmp.join("run");
    let out = learner(&[
        "train",
        "--engine",
        "sync",
        "--seed",
        "100",
        "--max-env-steps",
        "40000",
        "--final-eval-episodes",
        "10",
        "--out",
        &dir,
    ]);
    integration_tests::ok(&out);
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{dir}/metrics.json")).expect("metrics.json"),
    )
    .expect("valid JSON");
    let rows = eval_rows(&dir);
    assert_eq!(rows.len(), 40);
    for r in &rows {
        for col in ["q_mean", "q_max", "weight_norm"] {
            assert!(r[col].is_finite(), "{col} in {r:?}");
        }
        assert!(r["weight_norm"] > 0.0, "{r:?}");
        assert!(r["q_max"] >= r["q_mean"]);
    }
    // The best is the first evaluation with the highest mean return.
    let best = rows
        .iter()
        .fold(
            None::<&std::collections::HashMap<String, f64>>,
            |b, r| match b {
                Some(b) if b["mean_return"] >= r["mean_return"] => Some(b),
                _ => Some(r),
            },
        )
        .expect("evaluations");
    assert_eq!(
        m["best_eval_mean_return"].as_f64(),
        Some(best["mean_return"])
    );
    assert_eq!(m["best_eval_env_step"].as_f64(), Some(best["env_step"]));
    let first = rows
        .iter()
        .position(|r| r["mean_return"] >= 475.0)
        .expect("seed 100 solves within 40k env steps");
    let after = &rows[first + 1..];
    let kept = after.iter().filter(|r| r["mean_return"] >= 475.0).count();
    let want = kept as f64 / after.len() as f64;
    let got = m["evals_at_threshold_after_first_solve"]
        .as_f64()
        .expect("fraction");
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    assert_eq!(m["solved"], true);

    let bytes = std::fs::read(format!("{dir}/best.safetensors")).expect("best.safetensors");
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).expect("safetensors");
    let meta = meta.metadata().clone().expect("metadata");
    assert_eq!(meta["format"], "dqn-shm-policy");
    assert_eq!(
        meta["env_step"].parse::<f64>().expect("env_step"),
        best["env_step"]
    );
    assert_eq!(
        meta["eval_mean_return"].parse::<f64>().expect("return"),
        best["mean_return"]
    );
    let tensors = safetensors::SafeTensors::deserialize(&bytes).expect("tensors");
    let mut names: Vec<(String, Vec<usize>)> = tensors
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.shape().to_vec()))
        .collect();
    names.sort();
    assert_eq!(
        names,
        vec![
            ("0.bias".to_string(), vec![128]),
            ("0.weight".to_string(), vec![128, 4]),
            ("2.bias".to_string(), vec![128]),
            ("2.weight".to_string(), vec![128, 128]),
            ("4.bias".to_string(), vec![2]),
            ("4.weight".to_string(), vec![2, 128]),
        ],
        "the state_dict of nn.Sequential(Linear, ReLU, Linear, ReLU, Linear)"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("best eval") && stdout.contains("stayed solved"),
        "{stdout}"
    );
}
