//! The trainer's batched forward and backward passes over runs of observations. Layers
//! whose both sides are at least a vector wide (the hidden x hidden products) run on the
//! packing GEMM of [`dqn_nn::linalg`]; the narrow ones (the observation's input
//! layer, the action head) run on [`dqn_nn::kernels`], in the form that suits each
//! product, so that none pays a general GEMM's packing and edge handling for 2 or 4
//! columns.
//!
//! A run of `n` observations holds, per layer, a row-major `n x width` slice (one
//! observation per row; the columns of the trainer's column-major matrices). Every
//! element of every product is one chain over its inner dimension in a fixed order (the
//! narrow kernels' rule; matrixmultiply's kernel accumulates each element along the
//! inner dimension in order whatever the outer sizes, which the trainer's thread test
//! checks bit for bit), so a pass over part of a batch computes exactly the bits it
//! computes for those observations within the whole batch, and a gradient computed for
//! some output units exactly the bits of those units within the whole gradient: the
//! trainer's parts may be cut anywhere.

use dqn_nn::QNetwork;
use dqn_nn::kernels::{self, Broadcast, Dims, Dots, Finish, LANES, Start, Strided};
use dqn_nn::linalg::{self, MatRef};
use dqn_nn::qnet::LayerLayout;
use nalgebra::{DMatrixView, DMatrixViewMut};
use std::ops::Range;

use crate::workers::Cutter;

/// Most output units per gradient part of a narrow layer (a wide layer is cut into one
/// part per thread: each part of a GEMM packs its inputs again).
pub const GRADIENT_PART: usize = 32;

/// Whether a layer runs on the narrow kernels.
fn narrow(layer: &LayerLayout) -> bool {
    layer.fan_in < LANES || layer.fan_out < LANES
}

/// The weights of each narrow layer with a wide output (`fan_in x fan_out`, row-major),
/// for its forward broadcast product; empty for the other layers. Refreshed whenever the
/// weights change.
#[derive(Debug, Clone)]
pub struct Transposed {
    layers: Vec<Vec<f32>>,
}

impl Transposed {
    /// The transposes of `net`'s current weights.
    pub fn of(net: &QNetwork) -> Self {
        let mut t = Self {
            layers: net
                .layers()
                .iter()
                .map(|l| {
                    if narrow(l) && l.fan_out >= LANES {
                        vec![0.0; l.fan_in * l.fan_out]
                    } else {
                        Vec::new()
                    }
                })
                .collect(),
        };
        t.refresh(net);
        t
    }

    /// Takes in `net`'s weights after they changed.
    pub fn refresh(&mut self, net: &QNetwork) {
        for (layer, t) in net.layers().iter().zip(&mut self.layers) {
            if !t.is_empty() {
                kernels::transpose(
                    &net.params()[layer.weights()],
                    layer.fan_out,
                    layer.fan_in,
                    t,
                );
            }
        }
    }
}

/// Forward pass of `net` (whose transposes are `t`) over a run of `n` observations:
/// `acts[0]` holds the input, `acts[l + 1]` receives layer `l`'s output.
pub fn forward(net: &QNetwork, t: &Transposed, acts: &mut [&mut [f32]], n: usize) {
    let last = net.layers().len() - 1;
    let params = net.params();
    for (l, layer) in net.layers().iter().enumerate() {
        let (i, o) = (layer.fan_in, layer.fan_out);
        let (before, after) = acts.split_at_mut(l + 1);
        let (input, out) = (&before[l][..i * n], &mut after[0][..o * n]);
        let bias = &params[layer.bias()];
        let hidden = l != last;
        if !narrow(layer) {
            linalg::gemm(
                1.0,
                layer.weight_ref(params),
                MatRef::of(&DMatrixView::from_slice(input, i, n)),
                0.0,
                &mut DMatrixViewMut::from_slice(out, o, n),
            );
            for col in out.chunks_exact_mut(o) {
                for (v, b) in col.iter_mut().zip(bias) {
                    *v += b;
                    if hidden {
                        *v = v.max(0.0);
                    }
                }
            }
            continue;
        }
        let start = Start::Bias(bias);
        let finish = if hidden { Finish::Relu } else { Finish::Keep };
        let dims = Dims { m: n, n: o, k: i };
        if o >= LANES {
            Broadcast {
                dims,
                a: Strided {
                    data: input,
                    rs: i,
                    cs: 1,
                },
                b: &t.layers[l],
                ldb: o,
                start,
                finish,
            }
            .run(out, o);
        } else {
            Dots {
                dims,
                a: input,
                lda: i,
                bt: &params[layer.weights()],
                ldbt: i,
                start,
                finish,
            }
            .run(out, o);
        }
    }
}

/// Back-propagates `deltas[last]` (d loss / d output of the last layer) through `net`
/// over a run of `n` observations whose forward pass is in `acts`: `deltas[l - 1]`
/// receives d loss / d output of layer `l - 1`, through its ReLU.
pub fn back_deltas(net: &QNetwork, acts: &[&mut [f32]], deltas: &mut [&mut [f32]], n: usize) {
    let params = net.params();
    for (l, layer) in net.layers().iter().enumerate().skip(1).rev() {
        let (i, o) = (layer.fan_in, layer.fan_out);
        let (below, here) = deltas.split_at_mut(l);
        let (delta, below) = (&here[0][..o * n], &mut below[l - 1][..i * n]);
        let input = &acts[l][..i * n];
        // below[j, i] = sum_o delta[j, o] * W[o, i], zero where the ReLU was off.
        if narrow(layer) {
            Broadcast {
                dims: Dims { m: n, n: i, k: o },
                a: Strided {
                    data: delta,
                    rs: o,
                    cs: 1,
                },
                b: &params[layer.weights()],
                ldb: i,
                start: Start::Zero,
                finish: Finish::MaskedBy { act: input, ld: i },
            }
            .run(below, i);
            continue;
        }
        linalg::gemm(
            1.0,
            layer.weight_ref(params).t(),
            MatRef::of(&DMatrixView::from_slice(delta, o, n)),
            0.0,
            &mut DMatrixViewMut::from_slice(below, i, n),
        );
        for (d, a) in below.iter_mut().zip(input) {
            if *a <= 0.0 {
                *d = 0.0;
            }
        }
    }
}

/// The gradient of one layer's output units `outs`, over a whole batch of `n`
/// observations: `grad_w` (`outs.len() x fan_in`, row-major) and `grad_b`.
pub struct GradientPart<'a> {
    /// The layer's index.
    pub index: usize,
    /// The layer.
    pub layer: LayerLayout,
    /// Its output units.
    pub outs: Range<usize>,
    /// `grad W[o, i]` for `o` in `outs`, row-major.
    pub grad_w: &'a mut [f32],
    /// `grad b[o]` for `o` in `outs`.
    pub grad_b: &'a mut [f32],
}

impl GradientPart<'_> {
    /// `grad W[o, i] = sum_j delta[j, o] * input[j, i]` and `grad b[o] = sum_j delta[j,
    /// o]`, from the layer's output deltas and its input over the whole batch.
    pub fn compute(self, delta: &[f32], input: &[f32], n: usize) {
        let (i, o) = (self.layer.fan_in, self.layer.fan_out);
        let (o0, len) = (self.outs.start, self.outs.len());
        let (delta, input) = (&delta[..o * n], &input[..i * n]);
        self.grad_b.fill(0.0);
        for row in delta.chunks_exact(o) {
            for (g, d) in self.grad_b.iter_mut().zip(&row[self.outs.clone()]) {
                *g += d;
            }
        }
        if !narrow(&self.layer) {
            // Row-major grad W is column-major grad W^T = input * delta^T.
            let deltas = DMatrixView::from_slice(delta, o, n);
            linalg::gemm(
                1.0,
                MatRef::of(&DMatrixView::from_slice(input, i, n)),
                MatRef::of(&deltas.rows(o0, len)).t(),
                0.0,
                &mut DMatrixViewMut::from_slice(self.grad_w, i, len),
            );
            return;
        }
        if i >= LANES || len < LANES {
            Broadcast {
                dims: Dims { m: len, n: i, k: n },
                a: Strided {
                    data: &delta[o0..],
                    rs: 1,
                    cs: o,
                },
                b: input,
                ldb: i,
                start: Start::Zero,
                finish: Finish::Keep,
            }
            .run(self.grad_w, i);
            return;
        }
        // A narrow input side and a wide output (the input layer): grad W^T[i, o] as a
        // broadcast product a vector wide, then transposed.
        let mut transposed = [0.0f32; LANES * GRADIENT_PART];
        Broadcast {
            dims: Dims { m: i, n: len, k: n },
            a: Strided {
                data: input,
                rs: 1,
                cs: i,
            },
            b: &delta[o0..],
            ldb: o,
            start: Start::Zero,
            finish: Finish::Keep,
        }
        .run(&mut transposed, len);
        kernels::transpose(&transposed, i, len, self.grad_w);
    }
}

/// Every layer's gradient cut into parts, over `grad` laid out as `net`'s parameters
/// (each layer's weights, then its bias, layer after layer): a narrow layer's into parts
/// of at most [`GRADIENT_PART`] output units, a wide one's into `threads` parts of whole
/// vectors of units.
pub fn gradient_parts<'a>(
    net: &'a QNetwork,
    grad: &'a mut [f32],
    threads: usize,
) -> impl Iterator<Item = GradientPart<'a>> + 'a {
    let mut rest = Cutter::new(grad);
    let mut at = 0;
    net.layers()
        .iter()
        .enumerate()
        .flat_map(move |(index, layer)| {
            let (i, o) = (layer.fan_in, layer.fan_out);
            assert!(
                layer.weight_offset == at && layer.bias_offset == at + i * o,
                "parameters are laid out layer after layer, weights then bias"
            );
            at += i * o + o;
            let (weights, biases) = (rest.cut(i * o), rest.cut(o));
            let most = if narrow(layer) {
                GRADIENT_PART
            } else {
                o.div_ceil(threads).next_multiple_of(LANES)
            };
            weights
                .chunks_mut(most * i)
                .zip(biases.chunks_mut(most))
                .enumerate()
                .map(move |(c, (grad_w, grad_b))| GradientPart {
                    index,
                    layer: *layer,
                    outs: c * most..c * most + grad_b.len(),
                    grad_w,
                    grad_b,
                })
        })
}
