//! n-step returns end to end: the transitions a real run stores (read back from its
//! checkpoint's replay tensors) against what n-step sums over CartPole must be.

use integration_tests::{Scratch, episodes_without_wall, learner, metrics, ok, u};
use safetensors::SafeTensors;

/// The replay columns of a run's checkpoint that n-step returns shape.
struct Stored {
    reward: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    steps: Vec<u16>,
}

fn stored(dir: &str) -> Stored {
    let bytes = std::fs::read(format!("{dir}/checkpoint.safetensors")).expect("checkpoint");
    let st = SafeTensors::deserialize(&bytes).expect("safetensors");
    let raw = |name: &str| st.tensor(name).expect(name).data().to_vec();
    Stored {
        reward: raw("replay.reward")
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        terminated: raw("replay.terminated"),
        truncated: raw("replay.truncated"),
        steps: raw("replay.steps")
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect(),
    }
}

/// Checks every stored CartPole transition of a run with `--n-step n` (reward 1 a step,
/// gamma 0.99): a sum of k steps is `(1 - 0.99^k) / (1 - 0.99)`, a short one (k < n)
/// only where its episode ended, and each ended episode left exactly one tail of each
/// length 1..n. Returns how many transitions spanned all n steps.
fn check_sums(s: &Stored, n: u16, episodes_ended: usize) -> usize {
    let mut tails = vec![0usize; usize::from(n)];
    for i in 0..s.steps.len() {
        let k = s.steps[i];
        assert!((1..=n).contains(&k), "transition {i} spans {k} steps");
        let want = (1.0 - 0.99f64.powi(i32::from(k))) / (1.0 - 0.99);
        assert!(
            (f64::from(s.reward[i]) - want).abs() < 1e-4,
            "transition {i}: reward {} over {k} steps, want {want}",
            s.reward[i]
        );
        let ended = s.terminated[i] == 1 || s.truncated[i] == 1;
        if k < n {
            assert!(ended, "transition {i} spans {k} < {n} steps mid-episode");
            tails[usize::from(k)] += 1;
        }
    }
    for (k, &count) in tails.iter().enumerate().skip(1) {
        assert_eq!(count, episodes_ended, "tails of {k} steps");
    }
    s.steps.iter().filter(|&&k| k == n).count()
}

/// A CartPole run of `steps` env steps in `dir` with `flags`, checkpointed at its end
/// (with its replay).
fn train(dir: &str, steps: &str, flags: &[&str]) {
    let mut args = vec![
        "train",
        "--max-env-steps",
        steps,
        "--learning-starts",
        "500",
        "--checkpoint-every",
        steps,
        "--final-eval-episodes",
        "2",
        "--out",
        dir,
    ];
    args.extend(flags);
    ok(&learner(&args));
}

#[test]
fn a_sync_run_stores_n_step_sums_cut_at_every_episode_end() {
    let tmp = Scratch::new("nstep-sync");
    let dir = tmp.join("run");
    train(&dir, "4000", &["--engine", "sync", "--n-step", "3"]);
    let s = stored(&dir);
    // Every env step starts one stored transition, but the last two, still pending.
    let m = metrics(&dir);
    let steps = u(&m["env_steps"]) as usize;
    assert!((steps - 2..=steps).contains(&s.steps.len()));
    // The header row aside, one row per ended episode.
    let episodes = episodes_without_wall(&dir).len() - 1;
    assert!(episodes > 20, "{episodes} episodes");
    let full = check_sums(&s, 3, episodes);
    assert_eq!(full + 2 * episodes, s.steps.len());
}

#[test]
fn an_ipc_run_keeps_each_env_lane_in_its_own_window() {
    let tmp = Scratch::new("nstep-ipc");
    let dir = tmp.join("run");
    // Two actors of four interleaved env lanes each: were the lanes folded together, no
    // step would continue the one before it and every sum would be cut at one step.
    let lanes = ["--engine", "ipc", "--actors", "2", "--envs-per-actor", "4"];
    train(&dir, "6000", &[&lanes[..], &["--n-step", "4"]].concat());
    let m = metrics(&dir);
    assert_eq!(m["transitions_sent"], m["transitions_received"]);
    assert_eq!(u(&m["transitions_dropped"]), 0);
    let pending = u(&m["transitions_pending"]);
    // At most n - 1 steps wait in each of the 8 lanes.
    assert!(pending <= 3 * 8, "{pending} pending");
    assert_eq!(
        u(&m["transitions_received"]),
        u(&m["transitions_stored"])
            + pending
            + u(&m["transitions_rejected"])
            + u(&m["transitions_discarded"]),
        "every received step is stored, pending, rejected or discarded"
    );
    let s = stored(&dir);
    assert_eq!(s.steps.len() as u64, u(&m["transitions_stored"]));
    let episodes = episodes_without_wall(&dir).len() - 1;
    let full = check_sums(&s, 4, episodes);
    assert_eq!(full + 3 * episodes, s.steps.len());
}
