//! The DQN training step: batched forward and backward passes over the Q-network of
//! `dqn_common`, TD targets from a target network (optionally Double DQN), Huber or MSE
//! loss with importance weights, global-norm gradient clipping and Adam.

mod passes;

use crate::adam::{Adam, AdamParams};
use crate::replay::Batch;
use dqn_common::linalg;
use dqn_common::qnet::argmax;
use dqn_common::{Activations, NetError, QNetwork};
use nalgebra::DMatrix;
use passes::Transposed;

/// The regression loss on TD errors.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Loss {
    /// Huber with delta 1 (PyTorch's `smooth_l1_loss`): quadratic near 0, linear beyond.
    Huber,
    /// Mean squared error, as in the study.
    Mse,
}

/// Hyperparameters of the update.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrainerConfig {
    /// Adam's parameters.
    pub adam: AdamParams,
    /// Discount factor.
    pub gamma: f32,
    /// Regression loss.
    pub loss: Loss,
    /// Choose the next action with the online network and value it with the target one.
    pub double_dqn: bool,
    /// Rescale the gradient when its global L2 norm exceeds this (None: no clipping).
    pub max_grad_norm: Option<f32>,
}

/// What one training step reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Weighted mean loss of the batch before the update.
    pub loss: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// The loss, the gradient and every parameter after the update are finite; false
    /// means the run diverged.
    pub finite: bool,
}

/// Online and target networks with the optimiser and all scratch storage.
#[derive(Debug, Clone)]
pub struct Trainer {
    cfg: TrainerConfig,
    online: QNetwork,
    target: QNetwork,
    /// The narrow layers' weights of each network, transposed for the forward pass.
    online_t: Transposed,
    target_t: Transposed,
    adam: Adam,
    cur: Activations,
    next_online: Activations,
    next_target: Activations,
    /// Loss gradient with respect to each layer's output, `fan_out x capacity`.
    deltas: Vec<DMatrix<f32>>,
    grad: Vec<f32>,
    /// A transposed weight gradient on its way into `grad`.
    scratch: Vec<f32>,
    td: Vec<f32>,
    updates: u64,
}

impl Trainer {
    /// A trainer whose target network starts as a copy of `online`, for batches of up to
    /// `batch_capacity`.
    pub fn new(online: QNetwork, cfg: TrainerConfig, batch_capacity: usize) -> Self {
        let shape = online.shape().clone();
        let n = shape.num_params();
        Self {
            cfg,
            target: online.clone(),
            online_t: Transposed::of(&online),
            target_t: Transposed::of(&online),
            adam: Adam::new(n, cfg.adam),
            cur: Activations::new(&shape, batch_capacity),
            next_online: Activations::new(&shape, batch_capacity),
            next_target: Activations::new(&shape, batch_capacity),
            deltas: shape.sizes()[1..]
                .iter()
                .map(|&w| DMatrix::zeros(w, batch_capacity.max(1)))
                .collect(),
            grad: vec![0.0; n],
            scratch: Vec::new(),
            td: Vec::with_capacity(batch_capacity),
            online,
            updates: 0,
        }
    }

    /// The network being trained.
    pub fn online(&self) -> &QNetwork {
        &self.online
    }

    /// The target network.
    pub fn target(&self) -> &QNetwork {
        &self.target
    }

    /// Gradient steps taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The optimiser.
    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    /// Changes Adam's step size from the next update on.
    pub fn set_learning_rate(&mut self, learning_rate: f32) {
        self.adam.set_learning_rate(learning_rate);
    }

    /// Puts a checkpoint's networks, optimiser state and update count in place.
    pub fn restore(
        &mut self,
        online: &[f32],
        target: &[f32],
        adam: (&[f32], &[f32], u64),
        updates: u64,
    ) -> Result<(), NetError> {
        self.online.load_params(online)?;
        self.target.load_params(target)?;
        if !self.adam.restore(adam.0, adam.1, adam.2) {
            return Err(NetError::ParamCount {
                expected: self.online.params().len(),
                got: adam.0.len().min(adam.1.len()),
                shape: format!("{:?} (Adam moments)", self.online.shape().sizes()),
            });
        }
        self.online_t.refresh(&self.online);
        self.target_t.refresh(&self.target);
        self.updates = updates;
        Ok(())
    }

    /// TD errors `Q(s, a) - y` of the last batch, in batch order (for priority updates).
    pub fn td_errors(&self) -> &[f32] {
        &self.td
    }

    /// The gradient computed by the last [`Self::compute_gradients`].
    pub fn gradient(&self) -> &[f32] {
        &self.grad
    }

    /// One full update on `batch`: gradients, clipping, Adam. A non-finite loss or
    /// gradient skips the update (and is reported as not finite).
    pub fn train_step(&mut self, batch: &Batch) -> StepReport {
        let loss = self.compute_gradients(batch);
        let norm = linalg::sum_of_squares(&self.grad).sqrt() as f32;
        if !(loss.is_finite() && norm.is_finite()) {
            return StepReport {
                loss,
                grad_norm: norm,
                finite: false,
            };
        }
        if let Some(max) = self.cfg.max_grad_norm
            && norm > max
        {
            let scale = max / (norm + 1e-6);
            self.grad.iter_mut().for_each(|g| *g *= scale);
        }
        let finite = self.adam.step(self.online.params_mut(), &self.grad);
        self.online_t.refresh(&self.online);
        self.updates += 1;
        StepReport {
            loss,
            grad_norm: norm,
            finite,
        }
    }

    /// Moves the target network towards the online one: `target = tau * online +
    /// (1 - tau) * target` (tau = 1 is a hard copy).
    pub fn sync_target(&mut self, tau: f32) {
        let online = self.online.params();
        let target = self.target.params_mut();
        if tau >= 1.0 {
            target.copy_from_slice(online);
        } else {
            for (t, o) in target.iter_mut().zip(online) {
                *t = tau * o + (1.0 - tau) * *t;
            }
        }
        self.target_t.refresh(&self.target);
    }

    /// Fills [`Self::gradient`] with d(loss)/d(params) for `batch` and returns the loss.
    /// The TD target is held fixed, as PyTorch's `no_grad` target computation does.
    ///
    /// # Panics
    /// If `batch` is empty or larger than the capacity given to [`Self::new`].
    pub fn compute_gradients(&mut self, batch: &Batch) -> f32 {
        let n = batch.len();
        assert!(
            n > 0 && n <= self.cur.capacity(),
            "batch of {n} does not fit"
        );
        let d = self.online.shape().input();
        for (j, t) in batch.transitions.iter().enumerate() {
            self.cur
                .input_mut()
                .column_mut(j)
                .copy_from_slice(&t.obs[..d]);
            self.next_target
                .input_mut()
                .column_mut(j)
                .copy_from_slice(&t.next_obs[..d]);
            if self.cfg.double_dqn {
                self.next_online
                    .input_mut()
                    .column_mut(j)
                    .copy_from_slice(&t.next_obs[..d]);
            }
        }
        passes::forward(&self.online, &self.online_t, &mut self.cur, n);
        passes::forward(&self.target, &self.target_t, &mut self.next_target, n);
        if self.cfg.double_dqn {
            passes::forward(&self.online, &self.online_t, &mut self.next_online, n);
        }

        let last = self.deltas.len() - 1;
        let out_delta = &mut self.deltas[last];
        out_delta.columns_mut(0, n).fill(0.0);
        self.td.clear();
        let mut loss = 0.0f64;
        let (q, q_next_target) = (self.cur.output(), self.next_target.output());
        let heads = q.nrows();
        for (j, (t, &w)) in batch.transitions.iter().zip(&batch.weights).enumerate() {
            let next_col = &q_next_target.as_slice()[j * heads..(j + 1) * heads];
            let a_next = if self.cfg.double_dqn {
                let col = &self.next_online.output().as_slice()[j * heads..(j + 1) * heads];
                argmax(col)
            } else {
                argmax(next_col)
            } as usize;
            let bootstrap = if t.terminated != 0 {
                0.0
            } else {
                self.cfg.gamma * next_col[a_next]
            };
            let y = t.reward + bootstrap;
            let a = t.action as usize;
            let delta = q[(a, j)] - y;
            self.td.push(delta);
            let (l, dl) = match self.cfg.loss {
                Loss::Huber if delta.abs() <= 1.0 => (0.5 * delta * delta, delta),
                Loss::Huber => (delta.abs() - 0.5, delta.signum()),
                Loss::Mse => (delta * delta, 2.0 * delta),
            };
            loss += f64::from(w * l);
            out_delta[(a, j)] = w * dl / n as f32;
        }
        passes::backward(
            &self.online,
            &self.cur,
            &mut self.deltas,
            &mut self.grad,
            &mut self.scratch,
            n,
        );
        (loss / n as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Batch;
    use dqn_common::seed::{self, Stream};
    use dqn_common::{EnvId, NetShape, Observation, Transition};
    use rand::RngExt;

    /// `n` random transitions of `env` (its observation slots filled, the rest 0).
    fn batch_of(env: EnvId, n: usize, seed: u64) -> Batch {
        let spec = env.spec();
        let mut rng = seed::rng(seed, Stream::Replay, 0);
        let mut b = Batch::with_capacity(n);
        let random_obs = |rng: &mut seed::Rng| -> Observation {
            std::array::from_fn(|i| {
                if i < spec.obs_dim {
                    rng.random_range(-1.0..1.0)
                } else {
                    0.0
                }
            })
        };
        for _ in 0..n {
            let obs = random_obs(&mut rng);
            let next_obs = random_obs(&mut rng);
            b.transitions.push(Transition {
                obs,
                next_obs,
                action: rng.random_range(0..spec.num_actions as u32),
                reward: rng.random_range(-1.0..2.0),
                terminated: u32::from(rng.random_bool(0.3)),
                truncated: 0,
            });
            b.indices.push(0);
            b.weights.push(rng.random_range(0.2..1.0));
        }
        b
    }

    fn batch(n: usize, seed: u64) -> Batch {
        batch_of(EnvId::CartPole, n, seed)
    }

    fn trainer(hidden: &[usize], loss: Loss, double_dqn: bool) -> Trainer {
        trainer_of(EnvId::CartPole, hidden, loss, double_dqn)
    }

    fn trainer_of(env: EnvId, hidden: &[usize], loss: Loss, double_dqn: bool) -> Trainer {
        let shape = NetShape::for_env(env.spec(), hidden).expect("shape");
        let online = QNetwork::init(shape, &mut seed::rng(1, Stream::NetInit, 0));
        let cfg = TrainerConfig {
            adam: AdamParams::with_lr(1e-3),
            gamma: 0.9,
            loss,
            double_dqn,
            max_grad_norm: None,
        };
        let mut t = Trainer::new(online, cfg, 16);
        // A target network different from the online one, so Double DQN matters.
        let mut rng = seed::rng(2, Stream::NetInit, 0);
        let other = QNetwork::init(t.online.shape().clone(), &mut rng);
        t.target.params_mut().copy_from_slice(other.params());
        t.target_t.refresh(&t.target);
        t
    }

    /// f64 forward pass over the documented flat layout.
    fn forward64(shape: &NetShape, p: &[f64], x: &[f32]) -> Vec<f64> {
        let mut h: Vec<f64> = x[..shape.input()].iter().map(|v| f64::from(*v)).collect();
        let layers = shape.layers();
        for (l, layer) in layers.iter().enumerate() {
            let mut y: Vec<f64> = p[layer.bias()].to_vec();
            for (o, y) in y.iter_mut().enumerate() {
                for (i, hi) in h.iter().enumerate() {
                    *y += p[layer.weight_offset + o * layer.fan_in + i] * hi;
                }
                if l + 1 < layers.len() {
                    *y = y.max(0.0);
                }
            }
            h = y;
        }
        h
    }

    /// f64 loss with the TD targets fixed from the unperturbed networks.
    fn loss64(t: &Trainer, p: &[f64], b: &Batch) -> f64 {
        let shape = t.online.shape();
        let online: Vec<f64> = t.online.params().iter().map(|v| f64::from(*v)).collect();
        let target: Vec<f64> = t.target.params().iter().map(|v| f64::from(*v)).collect();
        let n = b.len() as f64;
        let mut total = 0.0;
        for (tr, &w) in b.transitions.iter().zip(&b.weights) {
            let qt = forward64(shape, &target, &tr.next_obs);
            let chooser = if t.cfg.double_dqn {
                forward64(shape, &online, &tr.next_obs)
            } else {
                qt.clone()
            };
            // The first of equal maxima, as `argmax` picks.
            let a_next =
                (0..chooser.len()).fold(
                    0,
                    |best, a| {
                        if chooser[a] > chooser[best] { a } else { best }
                    },
                );
            let boot = if tr.terminated != 0 {
                0.0
            } else {
                f64::from(t.cfg.gamma) * qt[a_next]
            };
            let y = f64::from(tr.reward) + boot;
            let d = forward64(shape, p, &tr.obs)[tr.action as usize] - y;
            let l = match t.cfg.loss {
                Loss::Huber if d.abs() <= 1.0 => 0.5 * d * d,
                Loss::Huber => d.abs() - 0.5,
                Loss::Mse => d * d,
            };
            total += f64::from(w) * l;
        }
        total / n
    }

    #[test]
    fn gradients_match_finite_differences() {
        // Narrow layers only (scalar tails, dot products), and wide hidden layers beside
        // a narrow input layer (its transposed gradient) and action head.
        for (env, loss, double, hidden) in [
            (EnvId::CartPole, Loss::Huber, true, &[7, 5][..]),
            (EnvId::CartPole, Loss::Mse, false, &[7, 5]),
            (EnvId::CartPole, Loss::Huber, false, &[20, 17]),
            (EnvId::Acrobot, Loss::Huber, true, &[16, 33]),
            (EnvId::MountainCar, Loss::Mse, false, &[7, 5]),
        ] {
            let mut t = trainer_of(env, hidden, loss, double);
            let b = batch_of(env, 12, 4);
            let reported = t.compute_gradients(&b);
            let p0: Vec<f64> = t.online.params().iter().map(|v| f64::from(*v)).collect();
            assert!((f64::from(reported) - loss64(&t, &p0, &b)).abs() < 1e-4);
            let h = 1e-5;
            let mut worst = 0.0f64;
            for k in 0..p0.len() {
                let mut p = p0.clone();
                p[k] += h;
                let up = loss64(&t, &p, &b);
                p[k] -= 2.0 * h;
                let down = loss64(&t, &p, &b);
                let numeric = (up - down) / (2.0 * h);
                let analytic = f64::from(t.gradient()[k]);
                let err = (numeric - analytic).abs() / (1e-3 + numeric.abs().max(analytic.abs()));
                worst = worst.max(err);
            }
            assert!(
                worst < 1e-2,
                "{env} {loss:?} double={double} {hidden:?}: worst relative error {worst}"
            );
        }
    }

    #[test]
    fn the_batched_passes_match_the_reference_forward() {
        for hidden in [&[64, 64][..], &[256, 256], &[20, 17], &[7, 5]] {
            let t = trainer(hidden, Loss::Huber, true);
            let b = batch(16, 3);
            let shape = t.online.shape().clone();
            let mut fast = Activations::new(&shape, 16);
            let mut reference = Activations::new(&shape, 16);
            for (j, tr) in b.transitions.iter().enumerate() {
                fast.input_mut().column_mut(j).copy_from_slice(&tr.obs[..4]);
                reference
                    .input_mut()
                    .column_mut(j)
                    .copy_from_slice(&tr.obs[..4]);
            }
            passes::forward(&t.online, &t.online_t, &mut fast, 16);
            t.online.forward_batch(&mut reference, 16);
            for l in 1..shape.sizes().len() {
                let (f, r) = (fast.layer(l), reference.layer(l));
                let worst = (f - r).abs().max();
                assert!(
                    worst <= 1e-5 * (1.0 + r.abs().max()),
                    "{hidden:?} layer {l}: {worst}"
                );
            }
        }
    }

    #[test]
    fn a_step_on_a_fixed_batch_lowers_the_loss() {
        let mut t = trainer(&[32, 32], Loss::Huber, false);
        let b = batch(16, 9);
        let first = t.train_step(&b).loss;
        let after_one = t.compute_gradients(&b);
        assert!(after_one < first, "{first} -> {after_one}");
        let mut last = after_one;
        for _ in 0..300 {
            last = t.train_step(&b).loss;
        }
        assert!(last < 0.2 * first, "{first} -> {last}");
        assert_eq!(t.updates(), 301);
    }

    #[test]
    fn clipping_bounds_the_step_and_sync_copies_or_blends() {
        let mut t = trainer(&[8], Loss::Mse, false);
        t.cfg.max_grad_norm = Some(1e-3);
        let report = t.train_step(&batch(8, 1));
        assert!(report.grad_norm > 1e-3);
        let clipped: f32 = t.gradient().iter().map(|g| g * g).sum::<f32>().sqrt();
        assert!(clipped <= 1.001e-3, "{clipped}");

        let before = t.target.params()[0];
        let online = t.online.params()[0];
        t.sync_target(0.25);
        assert!((t.target.params()[0] - (0.25 * online + 0.75 * before)).abs() < 1e-6);
        t.sync_target(1.0);
        assert_eq!(t.target.params(), t.online.params());
    }
}
