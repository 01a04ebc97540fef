//! The DQN training step: batched forward and backward passes over the Q-network of
//! `dqn_nn`, TD targets from a target network (optionally Double DQN), Huber or MSE
//! loss with importance weights, global-norm gradient clipping and Adam.
//!
//! A step runs in three phases, each cut into parts that the learner's threads share:
//! the forward passes, the TD errors and the deltas back through the layers, per run of
//! the batch's observations (one run per thread); the weight gradients, per run of each
//! layer's output units over the whole batch; the norm and Adam, per [`adam::PART`]
//! parameters. No part's arithmetic depends on where another was cut, and sums over
//! parts are taken in part order, so a step computes the same bits on any number of
//! threads.

mod passes;

pub use crate::workers::{MAX_THREADS, Workers, WorkersError};

use crate::adam::{self, Adam, AdamParams};
use crate::replay::Batch;
use crate::workers::{Cutter, split_evenly};
use dqn_nn::linalg;
use dqn_nn::{Activations, NetError, QNetwork};
use nalgebra::DMatrix;
use passes::Transposed;
use smallvec::SmallVec;
use std::ops::Range;

/// The regression loss on TD errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "app", derive(clap::ValueEnum))]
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

impl TrainerConfig {
    /// The discount of a bootstrap `steps` env steps ahead: `gamma^steps` (`gamma` itself
    /// for a single step, bit for bit).
    #[inline]
    pub fn discount(&self, steps: u16) -> f32 {
        (1..steps).fold(self.gamma, |d, _| d * self.gamma)
    }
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
    td: Vec<f32>,
    /// Each observation's weighted loss, summed in batch order.
    losses: Vec<f64>,
    workers: Workers,
    updates: u64,
}

impl Trainer {
    /// A trainer whose target network starts as a copy of `online`, for batches of up to
    /// `batch_capacity`, on the calling thread.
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
            td: Vec::with_capacity(batch_capacity),
            losses: Vec::with_capacity(batch_capacity),
            workers: Workers::serial(),
            online,
            updates: 0,
        }
    }

    /// The same trainer stepping on `workers` (the results do not change).
    pub fn with_workers(mut self, workers: Workers) -> Self {
        self.workers = workers;
        self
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
        let workers = self.workers.clone();
        workers.install(|| self.step_within(batch))
    }

    fn step_within(&mut self, batch: &Batch) -> StepReport {
        let loss = self.gradients_within(batch);
        let squares = self.workers.fold(
            self.grad.chunks(adam::PART),
            linalg::sum_of_squares,
            0.0f64,
            |sum, s| sum + s,
        );
        let norm = squares.sqrt() as f32;
        if !(loss.is_finite() && norm.is_finite()) {
            return StepReport {
                loss,
                grad_norm: norm,
                finite: false,
            };
        }
        let scale = match self.cfg.max_grad_norm {
            Some(max) if norm > max => max / (norm + 1e-6),
            _ => 1.0,
        };
        let finite = self.adam.step(
            self.online.params_mut(),
            &mut self.grad,
            scale,
            &self.workers,
        );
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
        let workers = self.workers.clone();
        workers.install(|| self.gradients_within(batch))
    }

    fn gradients_within(&mut self, batch: &Batch) -> f32 {
        let n = batch.len();
        assert!(
            n > 0 && n <= self.cur.capacity(),
            "batch of {n} does not fit"
        );
        self.td.resize(n, 0.0);
        self.losses.resize(n, 0.0);
        let Self {
            cfg,
            online,
            target,
            online_t,
            target_t,
            cur,
            next_online,
            next_target,
            deltas,
            grad,
            td,
            losses,
            workers,
            ..
        } = self;
        let nets = Nets {
            cfg: *cfg,
            online,
            target,
            online_t,
            target_t,
            batch,
        };
        {
            let mut cur_runs = LayerCutter::new(cur.layers_mut());
            let mut target_runs = LayerCutter::new(next_target.layers_mut());
            let mut online_runs = LayerCutter::new(if cfg.double_dqn {
                next_online.layers_mut()
            } else {
                &mut []
            });
            let mut delta_runs = LayerCutter::new(deltas);
            let (mut td_runs, mut loss_runs) =
                (Cutter::new(&mut td[..n]), Cutter::new(&mut losses[..n]));
            let parts = split_evenly(n, workers.threads()).map(|rows| RowPart {
                cur: cur_runs.cut(rows.len()),
                next_target: target_runs.cut(rows.len()),
                next_online: online_runs.cut(rows.len()),
                deltas: delta_runs.cut(rows.len()),
                td: td_runs.cut(rows.len()),
                losses: loss_runs.cut(rows.len()),
                rows,
            });
            workers.for_each(parts, |part| part.run(&nets));
        }

        let (cur, deltas) = (&*cur, &*deltas);
        workers.for_each(
            passes::gradient_parts(online, grad, workers.threads()),
            |part| {
                let l = part.index;
                part.compute(deltas[l].as_slice(), cur.layer(l).as_slice(), n);
            },
        );
        (losses[..n].iter().fold(0.0f64, |sum, l| sum + l) / n as f64) as f32
    }
}

/// What every part of a step reads.
struct Nets<'a> {
    cfg: TrainerConfig,
    online: &'a QNetwork,
    target: &'a QNetwork,
    online_t: &'a Transposed,
    target_t: &'a Transposed,
    batch: &'a Batch,
}

/// One run of a batch's observations, with its runs of every layer's activations and
/// deltas.
struct RowPart<'a> {
    rows: Range<usize>,
    cur: Runs<'a>,
    next_target: Runs<'a>,
    /// Empty without Double DQN.
    next_online: Runs<'a>,
    deltas: Runs<'a>,
    td: &'a mut [f32],
    losses: &'a mut [f64],
}

impl RowPart<'_> {
    /// Forward passes, TD errors and losses, and the deltas back to the first layer.
    fn run(mut self, nets: &Nets<'_>) {
        let cfg = nets.cfg;
        let nj = self.rows.len();
        let n = nets.batch.len() as f32;
        let records = &nets.batch.transitions;
        let transitions = self.rows.clone().map(|i| records.get(i));
        let weights = &nets.batch.weights[self.rows.clone()];
        let d = nets.online.shape().input();
        let double = !self.next_online.is_empty();
        for (jj, t) in transitions.clone().enumerate() {
            self.cur[0][jj * d..][..d].copy_from_slice(t.obs());
            self.next_target[0][jj * d..][..d].copy_from_slice(t.next_obs());
            if double {
                self.next_online[0][jj * d..][..d].copy_from_slice(t.next_obs());
            }
        }
        passes::forward(nets.online, nets.online_t, &mut self.cur, nj);
        passes::forward(nets.target, nets.target_t, &mut self.next_target, nj);
        if double {
            passes::forward(nets.online, nets.online_t, &mut self.next_online, nj);
        }

        let last = self.deltas.len() - 1;
        let head = nets.online.shape().head();
        let width = nets.online.shape().last_width();
        let out_delta = &mut self.deltas[last][..nj * width];
        out_delta.fill(0.0);
        let (raw, raw_next_target) = (&self.cur[last + 1], &self.next_target[last + 1]);
        for (jj, (t, &w)) in transitions.zip(weights).enumerate() {
            let row = jj * width..(jj + 1) * width;
            let next_target = &raw_next_target[row.clone()];
            let a_next = if double {
                head.greedy(&self.next_online[last + 1][row.clone()])
            } else {
                head.greedy(next_target)
            } as usize;
            let bootstrap = if t.terminated() != 0 {
                0.0
            } else {
                cfg.discount(t.steps()) * head.q(next_target, a_next)
            };
            let y = t.reward() + bootstrap;
            let a = t.action() as usize;
            let delta = head.q(&raw[row.clone()], a) - y;
            self.td[jj] = delta;
            let (l, dl) = match cfg.loss {
                Loss::Huber if delta.abs() <= 1.0 => (0.5 * delta * delta, delta),
                Loss::Huber => (delta.abs() - 0.5, delta.signum()),
                Loss::Mse => (delta * delta, 2.0 * delta),
            };
            self.losses[jj] = f64::from(w * l);
            head.backward(a, w * dl / n, &mut out_delta[row]);
        }
        passes::back_deltas(nets.online, &self.cur, &mut self.deltas, nj);
    }
}

/// One run of observations of every layer: row-major `rows x width` slices.
type Runs<'a> = SmallVec<[&'a mut [f32]; 8]>;

/// Cuts runs of observations off every layer's matrix (one observation per column) at
/// once.
struct LayerCutter<'a> {
    layers: SmallVec<[(Cutter<'a, f32>, usize); 8]>,
}

impl<'a> LayerCutter<'a> {
    fn new(mats: &'a mut [DMatrix<f32>]) -> Self {
        Self {
            layers: mats
                .iter_mut()
                .map(|m| {
                    let width = m.nrows();
                    (Cutter::new(m.as_mut_slice()), width)
                })
                .collect(),
        }
    }

    /// The next `rows` observations of every layer.
    fn cut(&mut self, rows: usize) -> Runs<'a> {
        self.layers
            .iter_mut()
            .map(|(cutter, width)| cutter.cut(rows * *width))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Batch;
    use dqn_env::{EnvId, Observation};
    use dqn_nn::{Head, NetShape};
    use dqn_rollout::seed::{self, Stream};
    use dqn_wire::Transition;
    use rand::RngExt;

    /// `n` random transitions of `env` (its observation slots filled, the rest 0).
    fn batch_of(env: EnvId, n: usize, seed: u64) -> Batch {
        let spec = env.spec();
        let mut rng = seed::rng(seed, Stream::Replay, 0);
        let layout = dqn_wire::RecordLayout::new(spec.obs_dim).expect("fits");
        let mut b = Batch::with_capacity(layout, n);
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
            b.transitions.push_transition(&Transition {
                obs,
                next_obs,
                action: rng.random_range(0..spec.num_actions as u32),
                reward: rng.random_range(-1.0..2.0),
                terminated: u8::from(rng.random_bool(0.3)),
                steps: rng.random_range(1..=dqn_wire::MAX_N_STEP),
                ..Transition::default()
            });
            b.indices.push(0);
            b.weights.push(rng.random_range(0.2..1.0));
        }
        b
    }

    fn batch(n: usize, seed: u64) -> Batch {
        batch_of(EnvId::CartPole, n, seed)
    }

    /// The update's settings at Adam's step 1e-3.
    fn config(gamma: f32, loss: Loss, double_dqn: bool, clip: Option<f32>) -> TrainerConfig {
        TrainerConfig {
            adam: AdamParams::with_lr(1e-3),
            gamma,
            loss,
            double_dqn,
            max_grad_norm: clip,
        }
    }

    fn trainer(hidden: &[usize], loss: Loss, double_dqn: bool) -> Trainer {
        trainer_of(EnvId::CartPole, hidden, loss, double_dqn)
    }

    fn trainer_of(env: EnvId, hidden: &[usize], loss: Loss, double_dqn: bool) -> Trainer {
        trainer_with(env, hidden, Head::Q, loss, double_dqn)
    }

    fn trainer_with(
        env: EnvId,
        hidden: &[usize],
        head: Head,
        loss: Loss,
        double_dqn: bool,
    ) -> Trainer {
        let shape = NetShape::for_env_with(env.spec(), hidden, head).expect("shape");
        let online = QNetwork::init(shape, &mut seed::rng(1, Stream::NetInit, 0));
        let mut t = Trainer::new(online, config(0.9, loss, double_dqn, None), 16);
        // A target network different from the online one, so Double DQN matters.
        let mut rng = seed::rng(2, Stream::NetInit, 0);
        let other = QNetwork::init(t.online.shape().clone(), &mut rng);
        t.target.params_mut().copy_from_slice(other.params());
        t.target_t.refresh(&t.target);
        t
    }

    /// f64 Q-values over the documented flat layout and head.
    fn forward64(shape: &NetShape, p: &[f64], x: &[f32]) -> Vec<f64> {
        let raw = layers64(shape, p, x);
        match shape.head() {
            Head::Q => raw,
            Head::Dueling => {
                let mean = raw[1..].iter().sum::<f64>() / (raw.len() - 1) as f64;
                raw[1..].iter().map(|a| raw[0] + a - mean).collect()
            }
        }
    }

    /// f64 last-layer outputs over the documented flat layout.
    fn layers64(shape: &NetShape, p: &[f64], x: &[f32]) -> Vec<f64> {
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
            let qt = forward64(shape, &target, tr.next_obs());
            let chooser = if t.cfg.double_dqn {
                forward64(shape, &online, tr.next_obs())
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
            let boot = if tr.terminated() != 0 {
                0.0
            } else {
                f64::from(t.cfg.gamma).powi(i32::from(tr.steps())) * qt[a_next]
            };
            let y = f64::from(tr.reward()) + boot;
            let d = forward64(shape, p, tr.obs())[tr.action() as usize] - y;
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
    fn a_bootstrap_k_steps_ahead_is_discounted_by_gamma_to_the_k() {
        let cfg = config(0.97, Loss::Huber, true, None);
        assert_eq!(
            cfg.discount(1).to_bits(),
            0.97f32.to_bits(),
            "one step: gamma"
        );
        for k in 2..=dqn_wire::MAX_N_STEP {
            let want = 0.97f64.powi(i32::from(k));
            assert!(
                (f64::from(cfg.discount(k)) - want).abs() < 1e-6,
                "{k} steps"
            );
        }
    }

    /// Relative error of the trainer's gradient for parameter `k` against a central
    /// finite difference of the f64 loss at `p0`.
    fn gradient_error(t: &Trainer, p0: &[f64], b: &Batch, k: usize) -> f64 {
        let h = 1e-5;
        let mut p = p0.to_vec();
        p[k] += h;
        let up = loss64(t, &p, b);
        p[k] -= 2.0 * h;
        let down = loss64(t, &p, b);
        let numeric = (up - down) / (2.0 * h);
        let analytic = f64::from(t.gradient()[k]);
        (numeric - analytic).abs() / (1e-3 + numeric.abs().max(analytic.abs()))
    }

    #[test]
    fn gradients_match_finite_differences() {
        // Narrow layers only (scalar tails, dot products), and wide hidden layers beside
        // a narrow input layer (its transposed gradient) and action head.
        // A dueling head on every env, with both losses and with and without Double DQN.
        for (env, head, loss, double, hidden) in [
            (EnvId::CartPole, Head::Q, Loss::Huber, true, &[7, 5][..]),
            (EnvId::CartPole, Head::Q, Loss::Mse, false, &[7, 5]),
            (EnvId::CartPole, Head::Q, Loss::Huber, false, &[20, 17]),
            (EnvId::Acrobot, Head::Q, Loss::Huber, true, &[16, 33]),
            (EnvId::MountainCar, Head::Q, Loss::Mse, false, &[7, 5]),
            (EnvId::CartPole, Head::Dueling, Loss::Huber, true, &[7, 5]),
            (EnvId::Acrobot, Head::Dueling, Loss::Mse, false, &[16, 33]),
            (
                EnvId::MountainCar,
                Head::Dueling,
                Loss::Huber,
                false,
                &[20, 17],
            ),
        ] {
            let mut t = trainer_with(env, hidden, head, loss, double);
            let b = batch_of(env, 12, 4);
            let reported = t.compute_gradients(&b);
            let p0: Vec<f64> = t.online.params().iter().map(|v| f64::from(*v)).collect();
            assert!((f64::from(reported) - loss64(&t, &p0, &b)).abs() < 1e-4);
            let worst = (0..p0.len())
                .map(|k| gradient_error(&t, &p0, &b, k))
                .fold(0.0f64, f64::max);
            assert!(
                worst < 1e-2,
                "{env} {head:?} {loss:?} double={double} {hidden:?}: worst relative error {worst}"
            );
        }
    }

    #[test]
    fn gradients_match_finite_differences_at_any_input_width() {
        // The input layer's weights at the far end of a 4096-wide observation included:
        // a sample of the parameters, spread over every layer.
        for dim in [1, 7, 129, 4096] {
            let shape = NetShape::with_head(dim, &[6], 3, Head::Q).expect("shape");
            let online = QNetwork::init(shape, &mut seed::rng(1, Stream::NetInit, 0));
            let mut t = Trainer::new(online, config(0.9, Loss::Huber, true, None), 8);
            let other = QNetwork::init(
                t.online.shape().clone(),
                &mut seed::rng(2, Stream::NetInit, 0),
            );
            t.target.params_mut().copy_from_slice(other.params());
            t.target_t.refresh(&t.target);
            let layout = dqn_wire::RecordLayout::new(dim).expect("fits");
            let mut rng = seed::rng(5, Stream::Replay, 0);
            let mut b = Batch::with_capacity(layout, 8);
            for _ in 0..8 {
                let obs: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
                let next: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
                let head = Transition {
                    action: rng.random_range(0..3),
                    reward: rng.random_range(-1.0..2.0),
                    terminated: u8::from(rng.random_bool(0.3)),
                    ..Transition::default()
                };
                b.transitions.push_fields(&head, &obs, &next);
                b.indices.push(0);
                b.weights.push(1.0);
            }
            let reported = t.compute_gradients(&b);
            let p0: Vec<f64> = t.online.params().iter().map(|v| f64::from(*v)).collect();
            assert!(
                (f64::from(reported) - loss64(&t, &p0, &b)).abs() < 1e-4,
                "D = {dim}"
            );
            let n = p0.len();
            let sample: Vec<usize> = (0..24).map(|i| i * (n - 1) / 23).chain([dim - 1]).collect();
            for k in sample {
                let err = gradient_error(&t, &p0, &b, k);
                assert!(err < 1e-2, "D = {dim}, parameter {k}: relative error {err}");
            }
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
                fast.input_mut().column_mut(j).copy_from_slice(tr.obs());
                reference
                    .input_mut()
                    .column_mut(j)
                    .copy_from_slice(tr.obs());
            }
            let mut runs: Vec<&mut [f32]> = fast
                .layers_mut()
                .iter_mut()
                .map(|m| m.as_mut_slice())
                .collect();
            passes::forward(&t.online, &t.online_t, &mut runs, 16);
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
    fn a_step_computes_the_same_bits_on_any_number_of_threads() {
        // Batches that split unevenly, shapes on every kernel path (narrow only, wide
        // hidden layers of one and several gradient parts), with and without Double DQN
        // and clipping, with either head; Adam over more than one part of parameters at
        // 256 x 256.
        for (hidden, head, double, clip, n) in [
            (&[64, 64][..], Head::Q, true, Some(0.5), 61),
            (&[256, 256], Head::Q, false, None, 64),
            (&[20, 17], Head::Q, true, None, 13),
            (&[7, 5], Head::Q, false, Some(1e-3), 5),
            (&[64, 64], Head::Dueling, true, None, 37),
        ] {
            let shape =
                NetShape::for_env_with(EnvId::CartPole.spec(), hidden, head).expect("shape");
            let online = QNetwork::init(shape, &mut seed::rng(3, Stream::NetInit, 0));
            let cfg = config(0.99, Loss::Huber, double, clip);
            let run = |threads: usize| {
                let workers = Workers::new(threads).expect("workers");
                let mut t = Trainer::new(online.clone(), cfg, 64).with_workers(workers);
                let mut trace = Vec::new();
                for step in 0..12 {
                    let r = t.train_step(&batch(n, step));
                    trace.extend([r.loss.to_bits(), r.grad_norm.to_bits()]);
                    trace.extend(t.td_errors().iter().map(|v| v.to_bits()));
                    if step % 5 == 4 {
                        t.sync_target(1.0);
                    }
                }
                let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                (trace, bits(t.online.params()), bits(t.gradient()))
            };
            let one = run(1);
            for threads in [2, 3, 4] {
                assert!(
                    run(threads) == one,
                    "{hidden:?} {head:?} double={double}: {threads} threads differ from one"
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
