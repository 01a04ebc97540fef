//! docs/usage/train.md's PyTorch snippets for loading a checkpoint, checked against real ones
//! (a plain and a dueling head).
//!
//! A CPU torch wheel is too heavy for CI, so `tests/python/pytorch_snippet.py`
//! reads the snippet out of docs/usage/train.md and checks with `safetensors` + numpy what torch
//! would: the imports, the exact keys and shapes its own state-dict expression yields for
//! its `nn.Sequential` (strict loading), and the Q-values of that network, which must equal
//! the learner's. The Python (with numpy and safetensors) comes from `DQN_PYTHON`, else
//! the test venv that `scripts/test` makes.

use dqn_nn::{Activations, QNetwork};
use integration_tests::{Scratch, learner, python, repo};
use std::path::Path;
use std::process::Command;

#[test]
fn the_documented_pytorch_snippet_loads_the_checkpoints_online_network() {
    check_snippet("q", &[]);
}

#[test]
fn the_documented_dueling_snippet_loads_a_dueling_checkpoint() {
    check_snippet("dueling", &["--dueling"]);
}

/// Trains a short sync run with `extra` flags and checks the snippet for `head` on its
/// checkpoint.
fn check_snippet(head: &str, extra: &[&str]) {
    let tmp = Scratch::new(&format!("pytorch-snippet-{head}"));
    let dir = tmp.join("run");
    let mut args = vec![
        "train",
        "--engine",
        "sync",
        "--seed",
        "3",
        "--max-env-steps",
        "1500",
        "--learning-starts",
        "500",
        "--eval-every",
        "1000",
        "--eval-episodes",
        "2",
        "--final-eval-episodes",
        "2",
        "--checkpoint-every",
        "1000",
        "--out",
        &dir,
    ];
    args.extend_from_slice(extra);
    let out = learner(&args);
    integration_tests::ok(&out);

    let ck = learner::engine::checkpoint::load(Path::new(&dir)).expect("checkpoint");
    let best = learner::engine::checkpoint::load_policy(&Path::new(&dir).join("best.safetensors"))
        .expect("the best policy");
    assert_eq!(
        best.net.shape().head().name(),
        head,
        "the policy file names its head"
    );
    let shape = ck.config.hyper.net_shape().expect("shape");
    assert_eq!(shape.head().name(), head);
    let net = QNetwork::from_params(shape, ck.agent.online.clone()).expect("online network");
    let obs: [[f32; 4]; 3] = [
        [0.01, -0.02, 0.03, 0.04],
        [0.5, 1.0, -0.1, -1.5],
        [-1.2, -0.3, 0.2, 0.9],
    ];
    let obs_json = serde_json::to_string(&obs).expect("json");

    let root = repo();
    let script = root.join("tests/python/pytorch_snippet.py");
    let py = python("DQN_PYTHON");
    let run = Command::new(&py)
        .arg(&script)
        .arg(root.join("docs/usage/train.md"))
        .arg(format!("{dir}/checkpoint.safetensors"))
        .arg(&obs_json)
        .arg(head)
        .output()
        .unwrap_or_else(|e| panic!("cannot start {} ({e})", py.display()));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        run.status.success(),
        "the PyTorch snippet check (docs/usage/train.md) failed with {}: {stderr}",
        py.display()
    );
    let q: Vec<Vec<f32>> = serde_json::from_slice(&run.stdout).expect("Q-values as JSON");
    assert_eq!(q.len(), obs.len());
    let mut acts = Activations::new(net.shape(), 1);
    for (o, py) in obs.iter().zip(&q) {
        let rust = net.q_values(o, &mut acts);
        assert_eq!(py.len(), rust.len());
        for (a, b) in py.iter().zip(rust) {
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "python {py:?} vs learner {rust:?}"
            );
        }
    }
}
