//! Adam with bias correction, in PyTorch's update form.

use crate::workers::Workers;

/// Adam hyperparameters (PyTorch's defaults apart from the learning rate).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AdamParams {
    /// Step size.
    pub learning_rate: f32,
    /// Decay of the first-moment estimate.
    pub beta1: f32,
    /// Decay of the second-moment estimate.
    pub beta2: f32,
    /// Added to the denominator for numerical stability.
    pub eps: f32,
}

impl AdamParams {
    /// PyTorch's defaults with the given learning rate.
    pub fn with_lr(learning_rate: f32) -> Self {
        Self {
            learning_rate,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Optimiser state for one flat parameter vector.
#[derive(Debug, Clone)]
pub struct Adam {
    params: AdamParams,
    m: Vec<f32>,
    v: Vec<f32>,
    steps: u64,
}

impl Adam {
    /// Zeroed moments for `n` parameters.
    pub fn new(n: usize, params: AdamParams) -> Self {
        Self {
            params,
            m: vec![0.0; n],
            v: vec![0.0; n],
            steps: 0,
        }
    }

    /// Changes the step size from the next update on (moments are kept).
    pub fn set_learning_rate(&mut self, learning_rate: f32) {
        self.params.learning_rate = learning_rate;
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The first and second moment estimates.
    pub fn moments(&self) -> (&[f32], &[f32]) {
        (&self.m, &self.v)
    }

    /// Replaces the state with a checkpoint's; false (and nothing changed) when the
    /// lengths do not match this optimiser's.
    pub fn restore(&mut self, m: &[f32], v: &[f32], steps: u64) -> bool {
        if m.len() != self.m.len() || v.len() != self.v.len() {
            return false;
        }
        self.m.copy_from_slice(m);
        self.v.copy_from_slice(v);
        self.steps = steps;
        true
    }

    /// One update on `grad` multiplied by `scale` first (the global-norm clip; the scaled
    /// gradient is left in `grad`), in parts of [`PART`] parameters spread over `workers`:
    /// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
    ///
    /// Every parameter's arithmetic is its own, so the result is the same for any number
    /// of threads. Returns false when a parameter came out NaN or infinite (the run
    /// diverged).
    pub fn step(
        &mut self,
        params: &mut [f32],
        grad: &mut [f32],
        scale: f32,
        workers: &Workers,
    ) -> bool {
        assert_eq!(params.len(), self.m.len(), "adam: parameter count differs");
        assert_eq!(grad.len(), self.m.len(), "adam: gradient length differs");
        self.steps += 1;
        let AdamParams {
            learning_rate,
            beta1,
            beta2,
            eps,
        } = self.params;
        let t = self.steps as i32;
        let c = Coefficients {
            beta1,
            beta2,
            one_minus_beta1: 1.0 - beta1,
            one_minus_beta2: 1.0 - beta2,
            step_size: learning_rate / (1.0 - beta1.powi(t)),
            bc2_sqrt: (1.0 - beta2.powi(t)).sqrt(),
            eps,
        };
        let parts = params
            .chunks_mut(PART)
            .zip(grad.chunks_mut(PART))
            .zip(self.m.chunks_mut(PART))
            .zip(self.v.chunks_mut(PART));
        workers.fold(
            parts,
            |(((p, g), m), v)| {
                if scale != 1.0 {
                    g.iter_mut().for_each(|g| *g *= scale);
                }
                update(p, g, m, v, c)
            },
            true,
            |all, finite| all && finite,
        )
    }
}

/// Parameters per part of an update that one thread takes.
pub const PART: usize = 8192;

/// The scalars of one update, computed once per step.
#[derive(Debug, Clone, Copy)]
struct Coefficients {
    beta1: f32,
    beta2: f32,
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    step_size: f32,
    bc2_sqrt: f32,
    eps: f32,
}

dqn_nn::multiversioned! {
    /// The update over every parameter, true when all came out finite.
    fn update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: Coefficients) -> bool
        => update_portable
}

/// Parameters per vector step: the arithmetic of one lane is the scalar formula, so the
/// result does not depend on the lane count or the instructions chosen.
const LANES: usize = 16;

#[inline(always)]
fn update_portable(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    c: Coefficients,
) -> bool {
    let head = p.len() - p.len() % LANES;
    let (p_head, p_tail) = p.split_at_mut(head);
    let (g_head, g_tail) = g.split_at(head);
    let (m_head, m_tail) = m.split_at_mut(head);
    let (v_head, v_tail) = v.split_at_mut(head);
    let mut finite = [true; LANES];
    for (((p, g), m), v) in p_head
        .as_chunks_mut::<LANES>()
        .0
        .iter_mut()
        .zip(g_head.as_chunks::<LANES>().0)
        .zip(m_head.as_chunks_mut::<LANES>().0)
        .zip(v_head.as_chunks_mut::<LANES>().0)
    {
        for k in 0..LANES {
            finite[k] &= one(&mut p[k], g[k], &mut m[k], &mut v[k], &c);
        }
    }
    let mut tail_finite = true;
    for (((p, g), m), v) in p_tail.iter_mut().zip(g_tail).zip(m_tail).zip(v_tail) {
        tail_finite &= one(p, *g, m, v, &c);
    }
    tail_finite && finite.iter().all(|f| *f)
}

/// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)` for one parameter;
/// true when `p` stays finite.
#[inline(always)]
fn one(p: &mut f32, g: f32, m: &mut f32, v: &mut f32, c: &Coefficients) -> bool {
    *m = flush_subnormal(c.beta1 * *m + c.one_minus_beta1 * g);
    *v = flush_subnormal(c.beta2 * *v + c.one_minus_beta2 * g * g);
    *p -= c.step_size * *m / (v.sqrt() / c.bc2_sqrt + c.eps);
    p.is_finite()
}

/// Moments of parameters whose gradient stays zero (dead ReLU units) decay geometrically
/// into the subnormal range, where x86 arithmetic is tens of times slower (see Adam in
/// docs/architecture.md); they are flushed to zero there instead (a select, not a
/// branch, so the loop stays vectorized).
#[inline(always)]
fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decaying_moments_never_go_subnormal() {
        let mut adam = Adam::new(1, AdamParams::with_lr(1e-3));
        let mut p = [0.5f32];
        assert!(adam.step(&mut p, &mut [1e-3], 1.0, &Workers::serial()));
        for _ in 0..5000 {
            assert!(adam.step(&mut p, &mut [0.0], 1.0, &Workers::serial()));
            assert!(!adam.m[0].is_subnormal() && !adam.v[0].is_subnormal());
        }
        assert_eq!(adam.m[0], 0.0);
    }

    #[test]
    fn first_step_moves_each_parameter_by_the_learning_rate() {
        // With bias correction, step 1 is lr * g / (|g| + eps') = lr * sign(g).
        let mut adam = Adam::new(3, AdamParams::with_lr(0.01));
        let mut p = [1.0f32, 2.0, 3.0];
        adam.step(&mut p, &mut [0.5, -2.0, 0.0], 1.0, &Workers::serial());
        assert!((p[0] - 0.99).abs() < 1e-6);
        assert!((p[1] - 2.01).abs() < 1e-6);
        assert_eq!(p[2], 3.0);
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn a_step_into_infinity_is_reported() {
        let mut adam = Adam::new(2, AdamParams::with_lr(1e38));
        let mut p = [f32::MAX, 0.0];
        assert!(
            !adam.step(&mut p, &mut [-1.0, 0.0], 1.0, &Workers::serial()),
            "{p:?}"
        );
    }

    #[test]
    fn the_vector_update_is_the_scalar_formula_bit_for_bit() {
        let n = 16 * 5 + 7;
        let g: Vec<f32> = (0..n).map(|i| (i as f32 * 0.7).sin() * 1e-2).collect();
        let mut fast = Adam::new(n, AdamParams::with_lr(3e-3));
        let mut p_fast: Vec<f32> = (0..n).map(|i| (i as f32).cos()).collect();
        let mut p_slow = p_fast.clone();
        let (mut m, mut v) = (vec![0.0f32; n], vec![0.0f32; n]);
        for t in 1..=50 {
            assert!(fast.step(&mut p_fast, &mut g.clone(), 1.0, &Workers::serial()));
            let (b1, b2, lr, eps) = (0.9f32, 0.999f32, 3e-3f32, 1e-8f32);
            let step_size = lr / (1.0 - b1.powi(t));
            let bc2 = (1.0 - b2.powi(t)).sqrt();
            for i in 0..n {
                m[i] = flush_subnormal(b1 * m[i] + (1.0 - b1) * g[i]);
                v[i] = flush_subnormal(b2 * v[i] + (1.0 - b2) * g[i] * g[i]);
                p_slow[i] -= step_size * m[i] / (v[i].sqrt() / bc2 + eps);
            }
        }
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&p_fast), bits(&p_slow));
        assert_eq!(bits(&fast.m), bits(&m));
        assert_eq!(bits(&fast.v), bits(&v));
    }

    #[test]
    fn a_non_finite_parameter_in_the_tail_is_reported() {
        let mut adam = Adam::new(17, AdamParams::with_lr(1e-3));
        let mut p = vec![0.0f32; 17];
        p[16] = f32::INFINITY;
        assert!(!adam.step(&mut p, &mut [0.0; 17], 1.0, &Workers::serial()));
        p[16] = 0.0;
        p[3] = f32::NAN;
        assert!(!adam.step(&mut p, &mut [0.0; 17], 1.0, &Workers::serial()));
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(2, AdamParams::with_lr(0.05));
        let mut p = [3.0f32, -4.0];
        for _ in 0..2000 {
            let g = [2.0 * p[0], 2.0 * p[1]];
            adam.step(&mut p, &mut g.clone(), 1.0, &Workers::serial());
        }
        assert!(p[0].abs() < 1e-2 && p[1].abs() < 1e-2, "{p:?}");
    }
}
