//! Greedy evaluation on environments seeded apart from training, stepped together so
//! that one batched forward pass serves every live episode.

use dqn_common::seed::{self, Stream};
use dqn_common::{Activations, CartPole, QNetwork};

/// Returns of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalResult {
    /// Mean return.
    pub mean: f64,
    /// Lowest return.
    pub min: f64,
    /// Highest return.
    pub max: f64,
}

/// Plays `episodes` greedy episodes; episode `k` resets from stream `Eval` index
/// `first_index + k` under `root`, so repeated evaluations face the same start states.
pub fn evaluate(net: &QNetwork, episodes: usize, root: u64, first_index: u64) -> EvalResult {
    let mut envs: Vec<(CartPole, [f32; 4], f64)> = (0..episodes)
        .map(|k| {
            let mut env = CartPole::new();
            let obs = env.reset(&mut seed::rng(root, Stream::Eval, first_index + k as u64));
            (env, obs, 0.0)
        })
        .collect();
    let mut acts = Activations::new(net.shape(), episodes);
    let mut live: Vec<usize> = (0..episodes).collect();
    let heads = net.shape().output();
    while !live.is_empty() {
        for (c, &e) in live.iter().enumerate() {
            acts.input_mut().column_mut(c).copy_from_slice(&envs[e].1);
        }
        net.forward_batch(&mut acts, live.len());
        let q = acts.output().as_slice();
        let mut c = 0;
        live.retain(|&e| {
            let action = dqn_common::qnet::argmax(&q[c * heads..(c + 1) * heads]);
            c += 1;
            let (env, obs, ret) = &mut envs[e];
            match env.step(action) {
                Ok(out) => {
                    *obs = out.obs;
                    *ret += f64::from(out.reward);
                    !(out.terminated || out.truncated)
                }
                Err(_) => false,
            }
        });
    }
    let returns = envs.iter().map(|e| e.2);
    let n = episodes.max(1) as f64;
    EvalResult {
        mean: returns.clone().sum::<f64>() / n,
        min: returns.clone().fold(f64::INFINITY, f64::min),
        max: returns.fold(f64::NEG_INFINITY, f64::max),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_common::NetShape;

    #[test]
    fn evaluation_is_deterministic_and_bounded() {
        let net = QNetwork::init(
            NetShape::cartpole(&[16]).expect("shape"),
            &mut seed::rng(0, Stream::NetInit, 0),
        );
        let a = evaluate(&net, 7, 3, 0);
        assert_eq!(a, evaluate(&net, 7, 3, 0));
        assert!(a.min >= 1.0 && a.max <= 500.0 && a.min <= a.mean && a.mean <= a.max);
        // Matches playing each episode alone with single-observation forwards.
        let mut acts = Activations::new(net.shape(), 1);
        let mut total = 0.0;
        for k in 0..7 {
            let mut env = CartPole::new();
            let mut obs = env.reset(&mut seed::rng(3, Stream::Eval, k));
            loop {
                let out = env
                    .step(net.greedy_action(&obs, &mut acts))
                    .expect("running");
                total += 1.0;
                obs = out.obs;
                if out.terminated || out.truncated {
                    break;
                }
            }
        }
        assert!((total / 7.0 - a.mean).abs() < 1e-9);
    }
}
