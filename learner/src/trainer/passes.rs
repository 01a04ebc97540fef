//! The trainer's batched forward and backward passes. Layers whose both sides are at least
//! a vector wide (the hidden x hidden products) run on the packing GEMM of
//! [`dqn_common::linalg`]; the narrow ones (the observation's input layer, the action
//! head) run on [`dqn_common::kernels`], in the form that suits each product, so that none
//! pays a general GEMM's packing and edge handling for 2 or 4 columns.
//!
//! Activations and deltas hold one observation per column: as slices, row-major
//! `n x width`.

use dqn_common::kernels::{self, Broadcast, Dims, Dots, Finish, LANES, Start, Strided};
use dqn_common::linalg::{self, MatRef};
use dqn_common::qnet::LayerLayout;
use dqn_common::{Activations, QNetwork};
use nalgebra::{DMatrix, DMatrixViewMut};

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

/// Forward pass of `net` (whose transposes are `t`) for the first `n` columns of
/// `acts`' input.
pub fn forward(net: &QNetwork, t: &Transposed, acts: &mut Activations, n: usize) {
    let last = net.layers().len() - 1;
    let params = net.params();
    for (l, layer) in net.layers().iter().enumerate() {
        let (input, out) = acts.layer_io(l);
        let (i, o) = (layer.fan_in, layer.fan_out);
        let bias = &params[layer.bias()];
        let hidden = l != last;
        if !narrow(layer) {
            linalg::gemm(
                1.0,
                layer.weight_ref(params),
                MatRef::of(&input.columns(0, n)),
                0.0,
                &mut out.columns_mut(0, n),
            );
            for col in out.as_mut_slice()[..o * n].chunks_exact_mut(o) {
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
                    data: input.as_slice(),
                    rs: i,
                    cs: 1,
                },
                b: &t.layers[l],
                ldb: o,
                start,
                finish,
            }
            .run(out.as_mut_slice(), o);
        } else {
            Dots {
                dims,
                a: input.as_slice(),
                lda: i,
                bt: &params[layer.weights()],
                ldbt: i,
                start,
                finish,
            }
            .run(out.as_mut_slice(), o);
        }
    }
}

/// Back-propagates `deltas[last]` (d loss / d output, one column per observation)
/// through `net`, whose forward pass over the same `n` columns is in `acts`, into `grad`
/// (laid out as the network's parameters). `scratch` holds a transposed gradient.
pub fn backward(
    net: &QNetwork,
    acts: &Activations,
    deltas: &mut [DMatrix<f32>],
    grad: &mut [f32],
    scratch: &mut Vec<f32>,
    n: usize,
) {
    let params = net.params();
    for (l, layer) in net.layers().iter().enumerate().rev() {
        let (i, o) = (layer.fan_in, layer.fan_out);
        let (below, here) = deltas.split_at_mut(l);
        let delta = &here[0].as_slice()[..o * n];
        let input = &acts.layer(l).as_slice()[..i * n];
        weight_gradient(
            layer,
            &here[0],
            acts.layer(l),
            &mut grad[layer.weights()],
            scratch,
            n,
        );
        let grad_b = &mut grad[layer.bias()];
        grad_b.fill(0.0);
        for col in delta.chunks_exact(o) {
            for (g, d) in grad_b.iter_mut().zip(col) {
                *g += d;
            }
        }
        if l == 0 {
            break;
        }
        // delta below[j, i] = sum_o delta[j, o] * W[o, i], through that layer's ReLU.
        let below = &mut below[l - 1];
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
            .run(below.as_mut_slice(), i);
            continue;
        }
        linalg::gemm(
            1.0,
            layer.weight_ref(params).t(),
            MatRef::of(&here[0].columns(0, n)),
            0.0,
            &mut below.columns_mut(0, n),
        );
        for (d, a) in below.as_mut_slice()[..i * n].iter_mut().zip(input) {
            if *a <= 0.0 {
                *d = 0.0;
            }
        }
    }
}

/// `grad W[o, i] = sum_j delta[j, o] * input[j, i]` for one layer, row-major.
fn weight_gradient(
    layer: &LayerLayout,
    delta: &DMatrix<f32>,
    input: &DMatrix<f32>,
    grad_w: &mut [f32],
    scratch: &mut Vec<f32>,
    n: usize,
) {
    let (i, o) = (layer.fan_in, layer.fan_out);
    if !narrow(layer) {
        // Row-major grad W is column-major grad W^T = input * delta^T.
        let mut grad_wt = DMatrixViewMut::from_slice(grad_w, i, o);
        linalg::gemm(
            1.0,
            MatRef::of(&input.columns(0, n)),
            MatRef::of(&delta.columns(0, n)).t(),
            0.0,
            &mut grad_wt,
        );
        return;
    }
    let (delta, input) = (&delta.as_slice()[..o * n], &input.as_slice()[..i * n]);
    if i >= LANES || o < LANES {
        Broadcast {
            dims: Dims { m: o, n: i, k: n },
            a: Strided {
                data: delta,
                rs: 1,
                cs: o,
            },
            b: input,
            ldb: i,
            start: Start::Zero,
            finish: Finish::Keep,
        }
        .run(grad_w, i);
        return;
    }
    // A narrow input side and a wide output (the input layer): grad W^T[i, o] as a
    // broadcast product 16 wide, then transposed.
    scratch.resize(i * o, 0.0);
    Broadcast {
        dims: Dims { m: i, n: o, k: n },
        a: Strided {
            data: input,
            rs: 1,
            cs: i,
        },
        b: delta,
        ldb: o,
        start: Start::Zero,
        finish: Finish::Keep,
    }
    .run(scratch, o);
    kernels::transpose(scratch, i, o, grad_w);
}
