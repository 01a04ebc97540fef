//! Adam with bias correction, in PyTorch's update form.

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

    /// One update: `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
    /// Returns false when a parameter came out NaN or infinite (the run diverged).
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) -> bool {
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
        let step_size = learning_rate / (1.0 - beta1.powi(t));
        let bc2_sqrt = (1.0 - beta2.powi(t)).sqrt();
        let mut finite = true;
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grad)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            *m = flush_subnormal(beta1 * *m + (1.0 - beta1) * g);
            *v = flush_subnormal(beta2 * *v + (1.0 - beta2) * g * g);
            *p -= step_size * *m / (v.sqrt() / bc2_sqrt + eps);
            finite &= p.is_finite();
        }
        finite
    }
}

/// Moments of parameters whose gradient stays zero (dead ReLU units) decay geometrically
/// into the subnormal range, where x86 arithmetic is tens of times slower (a measured 32x
/// slowdown of the whole step); they are flushed to zero there instead.
#[inline]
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
        assert!(adam.step(&mut p, &[1e-3]));
        for _ in 0..5000 {
            assert!(adam.step(&mut p, &[0.0]));
            assert!(!adam.m[0].is_subnormal() && !adam.v[0].is_subnormal());
        }
        assert_eq!(adam.m[0], 0.0);
    }

    #[test]
    fn first_step_moves_each_parameter_by_the_learning_rate() {
        // With bias correction, step 1 is lr * g / (|g| + eps') = lr * sign(g).
        let mut adam = Adam::new(3, AdamParams::with_lr(0.01));
        let mut p = [1.0f32, 2.0, 3.0];
        adam.step(&mut p, &[0.5, -2.0, 0.0]);
        assert!((p[0] - 0.99).abs() < 1e-6);
        assert!((p[1] - 2.01).abs() < 1e-6);
        assert_eq!(p[2], 3.0);
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn a_step_into_infinity_is_reported() {
        let mut adam = Adam::new(2, AdamParams::with_lr(1e38));
        let mut p = [f32::MAX, 0.0];
        assert!(!adam.step(&mut p, &[-1.0, 0.0]), "{p:?}");
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(2, AdamParams::with_lr(0.05));
        let mut p = [3.0f32, -4.0];
        for _ in 0..2000 {
            let g = [2.0 * p[0], 2.0 * p[1]];
            adam.step(&mut p, &g);
        }
        assert!(p[0].abs() < 1e-2 && p[1].abs() < 1e-2, "{p:?}");
    }
}
