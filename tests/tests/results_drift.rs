//! docs/results.md against this build: the per-seed rows of the deterministic sync
//! engine that `docs/measure.sh` wrote (between `<!-- measure:drift -->` markers) must
//! come out of the same commands again, exactly. A change to what they depend on (the
//! default preset, the env, the network, replay, the trainer, seeding) fails here until
//! the tables are measured again with `docs/measure.sh`.

use integration_tests::{Scratch, learner, metrics, ok, repo};

/// The rows of the drift table: (replay, seed, the other cells as written).
fn documented() -> Vec<(String, String, Vec<String>)> {
    let text = std::fs::read_to_string(repo().join("docs/results.md")).expect("docs/results.md");
    let (_, rest) = text
        .split_once("<!-- measure:drift -->")
        .expect("docs/results.md has a measure:drift block");
    let (block, _) = rest.split_once("<!-- /measure:drift -->").expect("its end");
    let rows: Vec<_> = block
        .lines()
        .filter(|l| l.starts_with("| uniform |") || l.starts_with("| per |"))
        .map(|l| {
            let cells: Vec<String> = l
                .trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_string())
                .collect();
            (cells[0].clone(), cells[1].clone(), cells[2..].to_vec())
        })
        .collect();
    assert!(
        rows.len() >= 3,
        "the measure:drift block of docs/results.md holds no rows: run `docs/measure.sh --only drift`"
    );
    rows
}

/// A number of metrics.json as docs/measure.py writes it (Python's repr of an int or a
/// float; `-` for none).
fn cell(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Null => "-".into(),
        serde_json::Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().expect("f64");
            if x.fract() == 0.0 && x.abs() < 1e16 {
                format!("{x:.1}")
            } else {
                format!("{x}")
            }
        }
        other => other.to_string(),
    }
}

#[test]
fn the_documented_sync_rows_come_out_of_this_build_exactly() {
    let tmp = Scratch::new("results-drift");
    for (replay, seed, cells) in documented() {
        let dir = tmp.join(&format!("{replay}-{seed}"));
        ok(&learner(&[
            "train",
            "--engine",
            "sync",
            "--replay",
            &replay,
            "--seed",
            &seed,
            "--until-solved",
            "--quiet",
            "--out",
            &dir,
        ]));
        let m = metrics(&dir);
        let got: Vec<String> = [
            "env_steps_to_solve",
            "episodes_to_solve",
            "updates",
            "final_eval_mean_return",
        ]
        .iter()
        .map(|k| cell(&m[*k]))
        .collect();
        assert_eq!(
            got, cells,
            "{replay} seed {seed}: this build no longer gives docs/results.md's numbers \
             (env steps to solve, episodes to solve, updates, final eval); re-measure the \
             tables with docs/measure.sh"
        );
    }
}
