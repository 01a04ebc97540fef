//! The Q-network: an MLP with ReLU hidden layers, on nalgebra.
//!
//! All parameters live in one flat `f32` vector, because that vector is what crosses
//! process boundaries (the learner publishes it, actors load it). Its layout is defined
//! here once, by [`NetShape::layers`]: for every layer in order, the weight matrix in
//! PyTorch's `nn.Linear` layout (`[out, in]`, row-major), then the bias (`[out]`). A
//! PyTorch `state_dict` of the same `nn.Sequential` is therefore the same bytes.
//!
//! A dueling network ([`Head::Dueling`], Wang et al. 2016) splits into its value and
//! advantage streams at the last layer: that layer has `1 + actions` outputs, the value
//! `V` first, then the advantages `A`, and the Q-values are `V + A - mean(A)`. The two
//! streams are one `nn.Linear` each in a PyTorch module; stacked as one `nn.Linear(h, 1 +
//! actions)` they keep the flat layout above, so the same `nn.Sequential` followed by a
//! parameterless combine step loads the same bytes (docs/usage/train.md has the module).

use crate::kernels::{self, Broadcast, Dims, Dots, Finish, LANES, Start, Strided};
use crate::linalg::{self, MatRef};
use nalgebra::DMatrix;
use rand::RngExt;
use std::sync::OnceLock;

/// Most rows for which a hidden layer's batched product reads the weights in place
/// ([`Broadcast`]): packing them, as the general GEMM does on every call, costs the
/// same for any number of rows, and pays for itself only over many (an actor stepping
/// 16 envs asks for 16 rows; the trainer's 64-row products were faster on the GEMM).
const IN_PLACE_ROWS: usize = 32;
/// Largest hidden weight matrix (in values) read in place: the product walks it once per
/// block of 6 rows, from L1 or L2 (128 x 128 is 64 KB): for an actor stepping 16 or 32
/// envs of the default 128 x 128 network it beats the packing GEMM (docs/results.md,
/// envs per actor); wider layers stay on the GEMM.
const IN_PLACE_WEIGHTS: usize = 128 * 128;

/// Whether a batched forward may read `layer`'s transposed weights in place: its output
/// is at least a vector wide, and its input narrow or its weights small.
fn reads_transposed(layer: &LayerLayout) -> bool {
    layer.fan_out >= LANES
        && (layer.fan_in < LANES || layer.fan_in * layer.fan_out <= IN_PLACE_WEIGHTS)
}

/// Where one layer's parameters sit in the flat vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerLayout {
    /// Inputs to the layer.
    pub fan_in: usize,
    /// Outputs of the layer.
    pub fan_out: usize,
    /// Offset of the `[fan_out, fan_in]` row-major weight matrix.
    pub weight_offset: usize,
    /// Offset of the `[fan_out]` bias.
    pub bias_offset: usize,
}

impl LayerLayout {
    /// Index range of the weights.
    pub fn weights(&self) -> std::ops::Range<usize> {
        self.weight_offset..self.weight_offset + self.fan_in * self.fan_out
    }

    /// Index range of the bias.
    pub fn bias(&self) -> std::ops::Range<usize> {
        self.bias_offset..self.bias_offset + self.fan_out
    }

    /// The weights `W` (`fan_out x fan_in`, row-major) as a GEMM operand.
    pub fn weight_ref<'a>(&self, params: &'a [f32]) -> MatRef<'a> {
        MatRef::row_major(&params[self.weights()], self.fan_out, self.fan_in)
    }
}

/// Why a network shape or parameter vector was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NetError {
    /// A layer width of zero.
    #[error("layer widths must be >= 1, got {0:?}")]
    ZeroWidth(Vec<usize>),
    /// A parameter vector of the wrong length for the shape.
    #[error("parameter vector has {got} values, the network {shape} needs {expected}")]
    ParamCount {
        /// Length given.
        got: usize,
        /// Length the shape needs.
        expected: usize,
        /// The shape, as text.
        shape: String,
    },
    /// Widths whose parameter count does not fit in memory arithmetic at all.
    #[error("layer widths {0:?} give more parameters than can be counted")]
    TooLarge(Vec<usize>),
    /// A network that does not fit in the memory available.
    #[error("network {shape}: {source}")]
    NoMemory {
        /// The shape, as text.
        shape: String,
        /// How much it needs and how much there is.
        source: dqn_os::memory::MemoryError,
    },
    /// A NaN or infinite parameter.
    #[error("parameter {index} is not finite ({value})")]
    NonFinite {
        /// Its index in the flat vector.
        index: usize,
        /// Its value, as text.
        value: String,
    },
}

/// How the last layer's outputs become Q-values.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum Head {
    /// The last layer's outputs are the Q-values.
    #[default]
    Q,
    /// The last layer's outputs are the value and the advantages: `Q = V + A - mean(A)`.
    Dueling,
}

impl Head {
    /// The head of a run that asked for `dueling` or not.
    pub fn of(dueling: bool) -> Self {
        if dueling { Self::Dueling } else { Self::Q }
    }

    /// Outputs of the last layer for `actions` Q-values (None if it cannot be counted).
    pub fn width(self, actions: usize) -> Option<usize> {
        match self {
            Self::Q => Some(actions),
            Self::Dueling => actions.checked_add(1),
        }
    }

    /// Its name in files and messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::Q => "q",
            Self::Dueling => "dueling",
        }
    }

    /// The Q-value of action `a` from one observation's last-layer outputs `raw`.
    #[inline]
    pub fn q(self, raw: &[f32], a: usize) -> f32 {
        match self {
            Self::Q => raw[a],
            Self::Dueling => raw[0] + (raw[1 + a] - mean(&raw[1..])),
        }
    }

    /// All Q-values of one observation's last-layer outputs `raw` into `q`.
    #[inline]
    pub fn q_values(self, raw: &[f32], q: &mut [f32]) {
        match self {
            Self::Q => q.copy_from_slice(raw),
            Self::Dueling => {
                let (v, m) = (raw[0], mean(&raw[1..]));
                for (q, adv) in q.iter_mut().zip(&raw[1..]) {
                    *q = v + (adv - m);
                }
            }
        }
    }

    /// The greedy action of one observation's last-layer outputs `raw`: [`argmax`] of
    /// its Q-values, as [`Self::q`] computes them.
    #[inline]
    pub fn greedy(self, raw: &[f32]) -> u32 {
        match self {
            Self::Q => argmax(raw),
            Self::Dueling => {
                let (v, m) = (raw[0], mean(&raw[1..]));
                let mut best = (0, v + (raw[1] - m));
                for (a, adv) in raw.iter().enumerate().skip(2) {
                    let q = v + (adv - m);
                    if q > best.1 {
                        best = (a - 1, q);
                    }
                }
                best.0 as u32
            }
        }
    }

    /// d loss / d (last-layer outputs) into `delta` (one observation's row), when d loss /
    /// d Q(a) is `g` and no other Q-value enters the loss.
    #[inline]
    pub fn backward(self, a: usize, g: f32, delta: &mut [f32]) {
        match self {
            Self::Q => delta[a] = g,
            Self::Dueling => {
                // dQ(a)/dV = 1; dQ(a)/dA(k) = [k = a] - 1/n.
                let share = g / (delta.len() - 1) as f32;
                delta[0] = g;
                delta[1..].fill(-share);
                delta[1 + a] += g;
            }
        }
    }
}

/// The mean of `values`, summed in order.
#[inline]
fn mean(values: &[f32]) -> f32 {
    values.iter().sum::<f32>() / values.len() as f32
}

/// Layer widths from input to output, e.g. `[4, 64, 64, 2]`, and the head on the last
/// layer (whose width is then the head's, e.g. `1 + 2` for a dueling one).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct NetShape {
    sizes: Vec<usize>,
    head: Head,
}

impl NetShape {
    /// A shape with the given input width, hidden widths and output width (Q-values).
    pub fn new(input: usize, hidden: &[usize], output: usize) -> Result<Self, NetError> {
        Self::with_head(input, hidden, output, Head::Q)
    }

    /// A shape with the given input width, hidden widths, number of actions and head.
    pub fn with_head(
        input: usize,
        hidden: &[usize],
        actions: usize,
        head: Head,
    ) -> Result<Self, NetError> {
        let mut sizes = Vec::with_capacity(hidden.len() + 2);
        sizes.push(input);
        sizes.extend_from_slice(hidden);
        sizes.push(actions);
        if sizes.contains(&0) {
            return Err(NetError::ZeroWidth(sizes));
        }
        let Some(last) = head.width(actions) else {
            return Err(NetError::TooLarge(sizes));
        };
        *sizes.last_mut().expect("an output width") = last;
        let count = sizes.windows(2).try_fold(0usize, |acc, w| {
            w[0].checked_mul(w[1])?.checked_add(w[1])?.checked_add(acc)
        });
        if count.is_none_or(|n| n.checked_mul(16).is_none()) {
            return Err(NetError::TooLarge(sizes));
        }
        Ok(Self { sizes, head })
    }

    /// Bytes of `copies` parameter vectors of this shape.
    pub fn param_bytes(&self, copies: u64) -> u64 {
        (self.num_params() as u64)
            .saturating_mul(4)
            .saturating_mul(copies)
    }

    /// Refuses a network whose working set (its parameters, their transposes for the
    /// batched forward, the weights received, scratch) does not fit in the memory
    /// available.
    pub fn check_fits(&self) -> Result<(), NetError> {
        dqn_os::memory::ensure(self.param_bytes(5)).map_err(|source| NetError::NoMemory {
            shape: self.to_string(),
            source,
        })
    }

    /// The shape for `env`: its observation in, one Q-value per action out.
    pub fn for_env(env: dqn_env::EnvSpec, hidden: &[usize]) -> Result<Self, NetError> {
        Self::new(env.obs_dim, hidden, env.num_actions)
    }

    /// The shape for `env` with the given head.
    pub fn for_env_with(
        env: dqn_env::EnvSpec,
        hidden: &[usize],
        head: Head,
    ) -> Result<Self, NetError> {
        Self::with_head(env.obs_dim, hidden, env.num_actions, head)
    }

    /// The CartPole shape: 4 observations in, 2 Q-values out.
    pub fn cartpole(hidden: &[usize]) -> Result<Self, NetError> {
        Self::for_env(dqn_env::EnvId::CartPole.spec(), hidden)
    }

    /// Layer widths from input to the last layer's outputs.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// How the last layer's outputs become Q-values.
    pub fn head(&self) -> Head {
        self.head
    }

    /// Outputs of the last layer (the number of actions, plus the value with a dueling
    /// head).
    pub fn last_width(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Input width.
    pub fn input(&self) -> usize {
        self.sizes[0]
    }

    /// Output width (the number of actions).
    pub fn output(&self) -> usize {
        match self.head {
            Head::Q => self.last_width(),
            Head::Dueling => self.last_width() - 1,
        }
    }

    /// Hidden widths.
    pub fn hidden(&self) -> &[usize] {
        &self.sizes[1..self.sizes.len() - 1]
    }

    /// The layout of every layer in the flat parameter vector, in order.
    pub fn layers(&self) -> Vec<LayerLayout> {
        let mut offset = 0;
        self.sizes
            .windows(2)
            .map(|w| {
                let (fan_in, fan_out) = (w[0], w[1]);
                let layer = LayerLayout {
                    fan_in,
                    fan_out,
                    weight_offset: offset,
                    bias_offset: offset + fan_in * fan_out,
                };
                offset += fan_in * fan_out + fan_out;
                layer
            })
            .collect()
    }

    /// Length of the flat parameter vector.
    pub fn num_params(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }
}

impl std::fmt::Display for NetShape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = self.sizes.iter().map(usize::to_string).collect();
        f.write_str(&parts.join("x"))?;
        match self.head {
            Head::Q => Ok(()),
            Head::Dueling => f.write_str(" dueling"),
        }
    }
}

/// Per-layer outputs of a forward pass for up to `capacity` observations, kept so that a
/// forward pass allocates nothing and a backward pass can reuse them.
#[derive(Debug, Clone)]
pub struct Activations {
    /// `layers[0]` is the input, `layers[l]` the (post-ReLU) output of layer `l`; each is
    /// `width x capacity`, one observation per column.
    layers: Vec<DMatrix<f32>>,
    /// The Q-values of a dueling head (`actions x capacity`); empty for a plain one,
    /// whose last layer holds them.
    q: DMatrix<f32>,
}

impl Activations {
    /// Storage for batches of up to `capacity` observations.
    pub fn new(shape: &NetShape, capacity: usize) -> Self {
        let cols = capacity.max(1);
        Self {
            layers: shape
                .sizes()
                .iter()
                .map(|&w| DMatrix::zeros(w, cols))
                .collect(),
            q: match shape.head() {
                Head::Q => DMatrix::zeros(0, 0),
                Head::Dueling => DMatrix::zeros(shape.output(), cols),
            },
        }
    }

    /// Largest batch this storage holds.
    pub fn capacity(&self) -> usize {
        self.layers[0].ncols()
    }

    /// The input matrix to fill, one observation per column.
    pub fn input_mut(&mut self) -> &mut DMatrix<f32> {
        &mut self.layers[0]
    }

    /// Every layer's matrix (0 is the input), for passes that cut them into runs of
    /// observations.
    pub fn layers_mut(&mut self) -> &mut [DMatrix<f32>] {
        &mut self.layers
    }

    /// Output of layer `l` (0 is the input) for all columns.
    pub fn layer(&self, l: usize) -> &DMatrix<f32> {
        &self.layers[l]
    }

    /// The Q-values, one column per observation.
    pub fn output(&self) -> &DMatrix<f32> {
        if self.q.is_empty() {
            &self.layers[self.layers.len() - 1]
        } else {
            &self.q
        }
    }

    /// The Q-values of the first `n` columns from the last layer's outputs, for `head`.
    fn combine(&mut self, head: Head, n: usize) {
        if head == Head::Q {
            return;
        }
        let raw = &self.layers[self.layers.len() - 1];
        let (width, actions) = (raw.nrows(), self.q.nrows());
        for (raw, q) in raw.as_slice()[..width * n]
            .chunks_exact(width)
            .zip(self.q.as_mut_slice().chunks_exact_mut(actions))
        {
            head.q_values(raw, q);
        }
    }
}

/// An MLP Q-network with its flat parameter vector.
#[derive(Debug, Clone)]
pub struct QNetwork {
    shape: NetShape,
    layers: Vec<LayerLayout>,
    params: Vec<f32>,
    /// Per layer, its weights transposed (`fan_in x fan_out`, row-major) where
    /// [`reads_transposed`], else empty: what the batched forward reads in place. Built
    /// on first use, dropped whenever the parameters change.
    transposed: OnceLock<Vec<Vec<f32>>>,
}

impl PartialEq for QNetwork {
    /// The same shape and parameters (the transposes are derived from them).
    fn eq(&self, other: &Self) -> bool {
        self.shape == other.shape && self.params == other.params
    }
}

impl QNetwork {
    /// PyTorch's default `nn.Linear` initialisation: every weight and bias drawn from
    /// U(-1/sqrt(fan_in), 1/sqrt(fan_in)), from the given seeded RNG.
    pub fn init<R: rand::Rng + ?Sized>(shape: NetShape, rng: &mut R) -> Self {
        let layers = shape.layers();
        let mut params = vec![0.0; shape.num_params()];
        for layer in &layers {
            let bound = 1.0 / (layer.fan_in as f32).sqrt();
            for p in &mut params[layer.weight_offset..layer.bias().end] {
                *p = rng.random_range(-bound..bound);
            }
        }
        Self {
            shape,
            layers,
            params,
            transposed: OnceLock::new(),
        }
    }

    /// A network with the given parameters; refuses a wrong length or non-finite values.
    pub fn from_params(shape: NetShape, params: Vec<f32>) -> Result<Self, NetError> {
        check_params(&shape, &params)?;
        Ok(Self {
            layers: shape.layers(),
            shape,
            params,
            transposed: OnceLock::new(),
        })
    }

    /// The network's shape.
    pub fn shape(&self) -> &NetShape {
        &self.shape
    }

    /// The layer layouts, in order.
    pub fn layers(&self) -> &[LayerLayout] {
        &self.layers
    }

    /// The flat parameter vector.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// The flat parameter vector, for an optimiser to update in place.
    pub fn params_mut(&mut self) -> &mut [f32] {
        self.transposed = OnceLock::new();
        &mut self.params
    }

    /// Overwrites the parameters with `src` (e.g. weights received from the learner).
    pub fn load_params(&mut self, src: &[f32]) -> Result<(), NetError> {
        check_params(&self.shape, src)?;
        self.params_mut().copy_from_slice(src);
        Ok(())
    }

    /// The transposed weights of the layers that [`reads_transposed`], built if the
    /// parameters changed since they were last needed.
    fn transposed(&self) -> &[Vec<f32>] {
        self.transposed.get_or_init(|| {
            self.layers
                .iter()
                .map(|layer| {
                    if !reads_transposed(layer) {
                        return Vec::new();
                    }
                    let mut t = vec![0.0; layer.fan_in * layer.fan_out];
                    kernels::transpose(
                        &self.params[layer.weights()],
                        layer.fan_out,
                        layer.fan_in,
                        &mut t,
                    );
                    t
                })
                .collect()
        })
    }

    /// Forward pass for the first `n` columns of `acts`' input; the Q-values land in
    /// `acts.output()`. One observation runs on the matrix-vector kernel; a batch runs
    /// its action head as dot products, its narrow input layer (and, for a few rows, a
    /// hidden layer of at most 128 x 128) as a product that reads the transposed weights
    /// in place, and the rest on the packing GEMM. The paths agree within rounding
    /// (1e-5 here), not to the bit.
    ///
    /// # Panics
    /// If `acts` was made for another shape or `n` exceeds its capacity (a programming
    /// error, not a data error).
    pub fn forward_batch(&self, acts: &mut Activations, n: usize) {
        assert!(
            n <= acts.capacity(),
            "batch {n} exceeds activations capacity"
        );
        self.layers_forward(acts, n);
        acts.combine(self.shape.head(), n);
    }

    /// Every layer of [`Self::forward_batch`], up to the last layer's outputs.
    fn layers_forward(&self, acts: &mut Activations, n: usize) {
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, after) = acts.layers.split_at_mut(l + 1);
            let (input, out) = (&before[l], &mut after[0]);
            let bias = &self.params[layer.bias()];
            if n == 1 {
                let y = &mut out.as_mut_slice()[..layer.fan_out];
                let x = &input.as_slice()[..layer.fan_in];
                linalg::affine_row_major(&self.params[layer.weights()], bias, x, y);
                if l != last {
                    y.iter_mut().for_each(|v| *v = v.max(0.0));
                }
                continue;
            }
            let (i, o) = (layer.fan_in, layer.fan_out);
            let dims = Dims { m: n, n: o, k: i };
            let start = Start::Bias(bias);
            let finish = if l == last {
                Finish::Keep
            } else {
                Finish::Relu
            };
            if o < LANES {
                // The action head: one dot product per Q-value.
                Dots {
                    dims,
                    a: input.as_slice(),
                    lda: i,
                    bt: &self.params[layer.weights()],
                    ldbt: i,
                    start,
                    finish,
                }
                .run(out.as_mut_slice(), o);
                continue;
            }
            if reads_transposed(layer) && (i < LANES || n <= IN_PLACE_ROWS) {
                Broadcast {
                    dims,
                    a: Strided {
                        data: input.as_slice(),
                        rs: i,
                        cs: 1,
                    },
                    b: &self.transposed()[l],
                    ldb: o,
                    start,
                    finish,
                }
                .run(out.as_mut_slice(), o);
                continue;
            }
            linalg::gemm(
                1.0,
                layer.weight_ref(&self.params),
                MatRef::of(&input.columns(0, n)),
                0.0,
                &mut out.columns_mut(0, n),
            );
            for col in out.as_mut_slice()[..layer.fan_out * n].chunks_exact_mut(layer.fan_out) {
                for (v, b) in col.iter_mut().zip(bias) {
                    *v += b;
                }
                if l != last {
                    col.iter_mut().for_each(|v| *v = v.max(0.0));
                }
            }
        }
    }

    /// Q-values of one observation, computed in `acts` (capacity >= 1).
    pub fn q_values<'a>(&self, obs: &[f32], acts: &'a mut Activations) -> &'a [f32] {
        acts.layers[0].column_mut(0).copy_from_slice(obs);
        self.forward_batch(acts, 1);
        let out = acts.output();
        &out.as_slice()[..out.nrows()]
    }

    /// The action with the largest Q-value (the first one on ties).
    pub fn greedy_action(&self, obs: &[f32], acts: &mut Activations) -> u32 {
        argmax(self.q_values(obs, acts))
    }

    /// With probability `epsilon` a uniformly random action (no forward pass), otherwise
    /// the greedy one.
    pub fn epsilon_greedy<R: rand::Rng + ?Sized>(
        &self,
        obs: &[f32],
        epsilon: f64,
        rng: &mut R,
        acts: &mut Activations,
    ) -> u32 {
        if rng.random::<f64>() < epsilon {
            rng.random_range(0..self.shape.output() as u32)
        } else {
            self.greedy_action(obs, acts)
        }
    }
}

/// Index of the largest value (the first one on ties; NaN never wins).
#[inline]
pub fn argmax(values: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate().skip(1) {
        if v > values[best] {
            best = i;
        }
    }
    best as u32
}

fn check_params(shape: &NetShape, params: &[f32]) -> Result<(), NetError> {
    if params.len() != shape.num_params() {
        return Err(NetError::ParamCount {
            got: params.len(),
            expected: shape.num_params(),
            shape: shape.to_string(),
        });
    }
    if let Some((index, value)) = params.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(NetError::NonFinite {
            index,
            value: value.to_string(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;

    fn net(hidden: &[usize], seed: u64) -> QNetwork {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        QNetwork::init(NetShape::cartpole(hidden).expect("shape"), &mut rng)
    }

    /// Plain-loop reference forward pass over the documented layout.
    fn reference(net: &QNetwork, obs: &[f32]) -> Vec<f32> {
        let mut x = obs.to_vec();
        let n = net.layers().len();
        for (l, layer) in net.layers().iter().enumerate() {
            let p = net.params();
            let mut y = vec![0.0f32; layer.fan_out];
            for (o, y) in y.iter_mut().enumerate() {
                let mut acc = 0.0f64;
                for (i, xi) in x.iter().enumerate() {
                    acc +=
                        f64::from(p[layer.weight_offset + o * layer.fan_in + i]) * f64::from(*xi);
                }
                acc += f64::from(p[layer.bias_offset + o]);
                *y = if l + 1 < n {
                    acc.max(0.0) as f32
                } else {
                    acc as f32
                };
            }
            x = y;
        }
        x
    }

    #[test]
    fn layout_matches_pytorch_sequential() {
        let shape = NetShape::cartpole(&[8, 8]).expect("shape");
        assert_eq!(shape.num_params(), 4 * 8 + 8 + 8 * 8 + 8 + 8 * 2 + 2);
        let layers = shape.layers();
        assert_eq!(layers[0].weights(), 0..32);
        assert_eq!(layers[0].bias(), 32..40);
        assert_eq!(layers[1].weights(), 40..104);
        assert_eq!(layers[2].weights(), 112..128);
        assert_eq!(layers[2].bias(), 128..130);
        assert_eq!(shape.num_params(), 130);
        assert_eq!(shape.to_string(), "4x8x8x2");
    }

    #[test]
    fn init_is_seeded_and_bounded_like_pytorch() {
        let a = net(&[64, 64], 3);
        assert_eq!(a, net(&[64, 64], 3));
        assert_ne!(a, net(&[64, 64], 4));
        for layer in a.layers() {
            let bound = 1.0 / (layer.fan_in as f32).sqrt();
            let slice = &a.params()[layer.weight_offset..layer.bias().end];
            assert!(slice.iter().all(|v| v.abs() <= bound));
            // Spread over the whole interval, not a narrower one.
            let max = slice.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(max > 0.9 * bound);
        }
    }

    #[test]
    fn forward_matches_reference_for_one_and_a_batch() {
        for hidden in [&[8, 8][..], &[64, 64], &[256, 256], &[3]] {
            let q = net(hidden, 11);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
            let batch: Vec<[f32; 4]> = (0..64)
                .map(|_| std::array::from_fn(|_| rng.random_range(-2.0..2.0)))
                .collect();
            let mut acts = Activations::new(q.shape(), 64);
            for (j, obs) in batch.iter().enumerate() {
                acts.input_mut().column_mut(j).copy_from_slice(obs);
            }
            q.forward_batch(&mut acts, 64);
            let batched = acts.output().clone();
            let mut one = Activations::new(q.shape(), 1);
            for (j, obs) in batch.iter().enumerate() {
                let expect = reference(&q, obs);
                let single = q.q_values(obs, &mut one).to_vec();
                for a in 0..2 {
                    assert!((single[a] - expect[a]).abs() < 1e-4, "{hidden:?} single");
                    assert!(
                        (batched[(a, j)] - expect[a]).abs() < 1e-4,
                        "{hidden:?} batch"
                    );
                }
            }
        }
    }

    #[test]
    fn every_batch_size_and_width_matches_the_reference_after_each_weights_change() {
        // Batches of 2..=33 rows cross from the in-place products to the packing GEMM
        // (over 32 rows, over 128 x 128 weights), and widths below a vector, at it and
        // above it; the transposes must follow every change of the parameters.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
        for hidden in [&[128, 128][..], &[16, 48], &[17, 15], &[64], &[129, 128]] {
            let mut q = net(hidden, 3);
            for change in 0..3 {
                for n in [2usize, 7, 16, 32, 33] {
                    let batch: Vec<[f32; 4]> = (0..n)
                        .map(|_| std::array::from_fn(|_| rng.random_range(-2.0..2.0)))
                        .collect();
                    let mut acts = Activations::new(q.shape(), n);
                    for (j, obs) in batch.iter().enumerate() {
                        acts.input_mut().column_mut(j).copy_from_slice(obs);
                    }
                    q.forward_batch(&mut acts, n);
                    for (j, obs) in batch.iter().enumerate() {
                        let expect = reference(&q, obs);
                        for (a, e) in expect.iter().enumerate() {
                            let got = acts.output()[(a, j)];
                            assert!(
                                (got - e).abs() < 1e-4,
                                "{hidden:?} n={n} change {change}: {got} against {e}"
                            );
                        }
                    }
                }
                // New weights, once loaded and once changed in place.
                let fresh = net(hidden, 100 + change);
                if change == 0 {
                    q.load_params(fresh.params()).expect("same shape");
                } else {
                    q.params_mut().copy_from_slice(fresh.params());
                }
            }
        }
    }

    #[test]
    fn a_dueling_head_adds_the_value_to_the_centred_advantages() {
        let shape = NetShape::for_env_with(dqn_env::EnvId::Acrobot.spec(), &[9, 17], Head::Dueling)
            .expect("shape");
        assert_eq!(shape.sizes(), &[6, 9, 17, 4]);
        assert_eq!((shape.output(), shape.last_width()), (3, 4));
        assert_eq!(shape.to_string(), "6x9x17x4 dueling");
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
        let q = QNetwork::init(shape, &mut rng);
        let obs: Vec<[f32; 6]> = (0..40)
            .map(|_| std::array::from_fn(|_| rng.random_range(-2.0..2.0)))
            .collect();
        let mut batch = Activations::new(q.shape(), obs.len());
        for (j, o) in obs.iter().enumerate() {
            batch.input_mut().column_mut(j).copy_from_slice(o);
        }
        q.forward_batch(&mut batch, obs.len());
        assert_eq!(batch.output().nrows(), 3);
        let mut one = Activations::new(q.shape(), 1);
        for (j, o) in obs.iter().enumerate() {
            let raw = reference(&q, o);
            let mean = (raw[1] + raw[2] + raw[3]) / 3.0;
            let want: Vec<f32> = (1..4).map(|k| raw[0] + raw[k] - mean).collect();
            let single = q.q_values(o, &mut one).to_vec();
            for a in 0..3 {
                assert!(
                    (single[a] - want[a]).abs() < 1e-4,
                    "single {single:?} {want:?}"
                );
                assert!((batch.output()[(a, j)] - want[a]).abs() < 1e-4, "batch");
                assert_eq!(Head::Dueling.q(&raw, a), {
                    let mut all = [0.0; 3];
                    Head::Dueling.q_values(&raw, &mut all);
                    all[a]
                });
            }
            assert_eq!(q.greedy_action(o, &mut one), argmax(&single));
            assert_eq!(Head::Dueling.greedy(&raw), {
                let mut all = [0.0; 3];
                Head::Dueling.q_values(&raw, &mut all);
                argmax(&all)
            });
        }
    }

    #[test]
    fn a_heads_backward_is_the_derivative_of_its_q_value() {
        let raw = [0.3f32, -1.0, 0.5, 2.0, 0.25];
        for head in [Head::Q, Head::Dueling] {
            let width = raw.len();
            let actions = if head == Head::Q { width } else { width - 1 };
            for a in 0..actions {
                let mut delta = vec![0.0f32; width];
                head.backward(a, 2.0, &mut delta);
                for k in 0..width {
                    let h = 1e-2;
                    let (mut up, mut down) = (raw, raw);
                    up[k] += h;
                    down[k] -= h;
                    let numeric = 2.0 * (head.q(&up, a) - head.q(&down, a)) / (2.0 * h);
                    assert!(
                        (numeric - delta[k]).abs() < 1e-3,
                        "{head:?} a={a} k={k}: {numeric} against {}",
                        delta[k]
                    );
                }
            }
        }
    }

    #[test]
    fn epsilon_greedy_explores_without_forward_and_exploits_greedily() {
        let q = net(&[16], 1);
        let mut acts = Activations::new(q.shape(), 1);
        let obs = [0.1, -0.2, 0.03, 0.4];
        let greedy = q.greedy_action(&obs, &mut acts);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
        assert!((0..100).all(|_| q.epsilon_greedy(&obs, 0.0, &mut rng, &mut acts) == greedy));
        let ones: u32 = (0..10_000)
            .map(|_| q.epsilon_greedy(&obs, 1.0, &mut rng, &mut acts))
            .sum();
        assert!((4_500..5_500).contains(&ones), "{ones}");
    }

    #[test]
    fn bad_parameters_are_refused() {
        let shape = NetShape::cartpole(&[4]).expect("shape");
        assert!(matches!(
            QNetwork::from_params(shape.clone(), vec![0.0; 3]),
            Err(NetError::ParamCount { got: 3, .. })
        ));
        let mut p = vec![0.0; shape.num_params()];
        p[5] = f32::NAN;
        assert!(matches!(
            QNetwork::from_params(shape.clone(), p),
            Err(NetError::NonFinite { index: 5, .. })
        ));
        assert!(matches!(
            NetShape::cartpole(&[0]),
            Err(NetError::ZeroWidth(_))
        ));
        assert!(matches!(
            NetShape::cartpole(&[usize::MAX]),
            Err(NetError::TooLarge(_))
        ));
        assert!(matches!(
            NetShape::cartpole(&[1 << 40, 1 << 40]),
            Err(NetError::TooLarge(_))
        ));
        let huge = NetShape::cartpole(&[100_000, 100_000]).expect("countable");
        assert!(matches!(huge.check_fits(), Err(NetError::NoMemory { .. })));
        assert_eq!(argmax(&[1.0, f32::NAN, 3.0]), 2);
    }
}
