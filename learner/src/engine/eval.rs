//! Greedy evaluation on environments seeded apart from training, stepped together so
//! that one batched forward pass serves every live episode.

use dqn_env::{AnyEnv, Env, EnvError, EnvId, Observation};
use dqn_nn::{Activations, QNetwork};
use dqn_rollout::seed::{self, Stream};

/// Returns of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalResult {
    /// Mean return (over the episodes that finished).
    pub mean: f64,
    /// Lowest return.
    pub min: f64,
    /// Highest return.
    pub max: f64,
    /// Episodes that finished.
    pub episodes: usize,
    /// `stop` cut the evaluation short.
    pub interrupted: bool,
    /// Mean over the states visited of the greedy action's Q-value: a policy that
    /// balances for good converges to 1 / (1 - gamma); growth far beyond it is the
    /// overestimation that precedes a collapse.
    pub q_mean: f64,
    /// Largest greedy Q-value seen.
    pub q_max: f64,
}

/// Index offset of the final evaluation's episodes in the `Eval` stream, apart from the
/// periodic evaluations' (so `learner evaluate` with a run's seed and last network plays
/// that run's final evaluation again).
pub const FINAL_EVAL_INDEX: u64 = 1 << 32;

/// The greedy episodes one evaluation played to their end, in the order they started.
#[derive(Debug, Clone, PartialEq)]
pub struct Played {
    /// Return of each finished episode.
    pub returns: Vec<f64>,
    /// Length (env steps) of each finished episode.
    pub lengths: Vec<u32>,
    /// `stop` cut the evaluation short.
    pub interrupted: bool,
    /// Sum, count and largest of the greedy action's Q-values over the states visited.
    q: (f64, u64, f64),
}

impl Played {
    /// Mean, lowest and highest return and the Q-value figures of these episodes.
    pub fn summary(&self) -> EvalResult {
        let n = self.returns.len();
        let (q_sum, q_seen, q_max) = self.q;
        EvalResult {
            mean: self.returns.iter().fold(0.0, |a, r| a + r) / n.max(1) as f64,
            min: self.returns.iter().copied().fold(f64::INFINITY, f64::min),
            max: self
                .returns
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max),
            episodes: n,
            interrupted: self.interrupted,
            q_mean: q_sum / q_seen.max(1) as f64,
            q_max,
        }
    }
}

/// Plays `episodes` greedy episodes of `env`; episode `k` resets from stream `Eval` index
/// `first_index + k` under `root`, so repeated evaluations face the same start states.
/// `stop` is asked before every step of the episodes; when it says stop, the episodes
/// that finished make the result. An external env cannot be evaluated here.
pub fn evaluate(
    env: EnvId,
    net: &QNetwork,
    episodes: usize,
    root: u64,
    first_index: u64,
    stop: &dyn Fn() -> bool,
) -> Result<EvalResult, EnvError> {
    Ok(play(env, net, episodes, root, first_index, stop)?.summary())
}

/// Plays the episodes of [`evaluate`] and keeps each one's return and length.
pub fn play(
    env: EnvId,
    net: &QNetwork,
    episodes: usize,
    root: u64,
    first_index: u64,
    stop: &dyn Fn() -> bool,
) -> Result<Played, EnvError> {
    let dim = env.spec().obs_dim;
    let mut envs: Vec<(AnyEnv, Observation, f64, u32)> = (0..episodes)
        .map(|k| {
            let mut env = AnyEnv::new(env)?;
            let obs = env.reset(&mut seed::rng(root, Stream::Eval, first_index + k as u64));
            Ok((env, obs, 0.0, 0))
        })
        .collect::<Result<_, EnvError>>()?;
    let mut acts = Activations::new(net.shape(), episodes);
    let mut live: Vec<usize> = (0..episodes).collect();
    let heads = net.shape().output();
    let mut interrupted = false;
    let (mut q_sum, mut q_max, mut q_seen) = (0.0_f64, f64::NEG_INFINITY, 0_u64);
    while !live.is_empty() {
        if stop() {
            interrupted = true;
            break;
        }
        for (c, &e) in live.iter().enumerate() {
            acts.input_mut()
                .column_mut(c)
                .copy_from_slice(&envs[e].1[..dim]);
        }
        net.forward_batch(&mut acts, live.len());
        let q = acts.output().as_slice();
        let mut c = 0;
        live.retain(|&e| {
            let row = &q[c * heads..(c + 1) * heads];
            let action = dqn_nn::qnet::argmax(row);
            let best = f64::from(row[action as usize]);
            q_sum += best;
            q_max = q_max.max(best);
            q_seen += 1;
            c += 1;
            let (env, obs, ret, len) = &mut envs[e];
            match env.step(action) {
                Ok(out) => {
                    *obs = out.obs;
                    *ret += f64::from(out.reward);
                    *len += 1;
                    !(out.terminated || out.truncated)
                }
                Err(_) => false,
            }
        });
    }
    let mut finished = vec![true; episodes];
    for &e in &live {
        finished[e] = false;
    }
    let done = || envs.iter().zip(&finished).filter(|(_, done)| **done);
    Ok(Played {
        returns: done().map(|(e, _)| e.2).collect(),
        lengths: done().map(|(e, _)| e.3).collect(),
        interrupted,
        q: (q_sum, q_seen, q_max),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_nn::NetShape;

    #[test]
    fn evaluation_is_deterministic_and_matches_single_episodes_on_every_env() {
        for id in EnvId::ALL {
            let net = QNetwork::init(
                NetShape::for_env(id.spec(), &[16]).expect("shape"),
                &mut seed::rng(0, Stream::NetInit, 0),
            );
            let never = || false;
            let a = evaluate(id, &net, 7, 3, 0, &never).expect("built in");
            assert_eq!(a, evaluate(id, &net, 7, 3, 0, &never).expect("built in"));
            assert_eq!((a.episodes, a.interrupted), (7, false));
            assert!(a.min <= a.mean && a.mean <= a.max, "{id}: {a:?}");
            // Matches playing each episode alone with single-observation forwards.
            let mut acts = Activations::new(net.shape(), 1);
            let mut total = 0.0;
            let mut steps = 0_u64;
            for k in 0..7 {
                let mut env = AnyEnv::new(id).expect("built in");
                let mut obs = env.reset(&mut seed::rng(3, Stream::Eval, k));
                loop {
                    let action = net.greedy_action(&obs[..id.spec().obs_dim], &mut acts);
                    let out = env.step(action).expect("running");
                    total += f64::from(out.reward);
                    steps += 1;
                    obs = out.obs;
                    if out.terminated || out.truncated {
                        break;
                    }
                }
            }
            assert!((total / 7.0 - a.mean).abs() < 1e-9, "{id}");
            let played = play(id, &net, 7, 3, 0, &never).expect("built in");
            assert_eq!(played.summary(), a);
            assert_eq!(played.lengths.len(), 7);
            assert_eq!(
                played.lengths.iter().map(|&l| u64::from(l)).sum::<u64>(),
                steps,
                "{id}"
            );
        }
    }

    #[test]
    fn a_stop_request_ends_the_evaluation_with_the_episodes_that_finished() {
        let net = QNetwork::init(
            NetShape::cartpole(&[16]).expect("shape"),
            &mut seed::rng(0, Stream::NetInit, 0),
        );
        let r = evaluate(EnvId::CartPole, &net, 1000, 3, 0, &|| true).expect("built in");
        assert!(r.interrupted);
        assert_eq!(r.episodes, 0);
        let steps = std::cell::Cell::new(0);
        let r = evaluate(EnvId::CartPole, &net, 50, 3, 0, &|| {
            steps.set(steps.get() + 1);
            steps.get() > 5
        })
        .expect("built in");
        assert!(r.interrupted && r.episodes < 50, "{r:?}");
    }
}
