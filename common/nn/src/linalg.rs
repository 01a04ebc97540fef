//! The two dense kernels the network needs, over nalgebra storage.
//!
//! Batched products go straight to matrixmultiply (the GEMM backend nalgebra itself uses,
//! with run-time AVX2/FMA/AVX-512 selection). Calling it directly, rather than through
//! `Matrix::gemm`, keeps every product on the packed kernel: nalgebra routes products with
//! a dimension of 5 or less (our 4-wide input and 2-wide output layers) to scalar loops
//! that cost more than the GEMM itself. matrixmultiply allocates one packing buffer per
//! call; nothing else here allocates.

use nalgebra::{Dim, Matrix, RawStorage, RawStorageMut};
use std::marker::PhantomData;

/// A read-only strided matrix operand: `rows x cols`, element `(r, c)` at
/// `ptr + r * rs + c * cs`.
#[derive(Debug, Clone, Copy)]
pub struct MatRef<'a> {
    ptr: *const f32,
    rows: usize,
    cols: usize,
    rs: isize,
    cs: isize,
    _life: PhantomData<&'a [f32]>,
}

impl<'a> MatRef<'a> {
    /// A row-major `rows x cols` matrix over `data`.
    ///
    /// # Panics
    /// If `data` is shorter than `rows * cols`.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert!(data.len() >= rows * cols, "row-major operand out of bounds");
        Self {
            ptr: data.as_ptr(),
            rows,
            cols,
            rs: cols as isize,
            cs: 1,
            _life: PhantomData,
        }
    }

    /// Any nalgebra matrix or view of f32.
    pub fn of<R: Dim, C: Dim, S: RawStorage<f32, R, C>>(m: &'a Matrix<f32, R, C, S>) -> Self {
        let (rs, cs) = m.strides();
        Self {
            ptr: m.as_ptr(),
            rows: m.nrows(),
            cols: m.ncols(),
            rs: rs as isize,
            cs: cs as isize,
            _life: PhantomData,
        }
    }

    /// The transpose, without copying.
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }
}

/// `c = alpha * a * b + beta * c`; when `beta` is 0, `c` is not read.
///
/// # Panics
/// If the shapes do not agree (a programming error).
pub fn gemm<R: Dim, C: Dim, S: RawStorageMut<f32, R, C>>(
    alpha: f32,
    a: MatRef<'_>,
    b: MatRef<'_>,
    beta: f32,
    c: &mut Matrix<f32, R, C, S>,
) {
    assert_eq!(a.cols, b.rows, "gemm: inner dimensions differ");
    assert_eq!((a.rows, b.cols), c.shape(), "gemm: output shape differs");
    if c.is_empty() {
        return;
    }
    let (rsc, csc) = c.strides();
    // SAFETY: `a` and `b` were built from live borrows (a slice checked for length, or an
    // nalgebra matrix whose shape and strides nalgebra guarantees in bounds); `c` is a
    // unique borrow of an nalgebra matrix, so it aliases neither input; the shapes were
    // checked above to match what sgemm is told.
    unsafe {
        matrixmultiply::sgemm(
            a.rows,
            a.cols,
            b.cols,
            alpha,
            a.ptr,
            a.rs,
            a.cs,
            b.ptr,
            b.rs,
            b.cs,
            beta,
            c.as_mut_ptr(),
            rsc as isize,
            csc as isize,
        );
    }
}

/// `y[o] = bias[o] + dot(w[o, :], x)` for a row-major `w` of `y.len() x x.len()`: the
/// single-observation layer, compiled for the CPU's vector instructions.
///
/// # Panics
/// If the lengths do not agree (a programming error).
#[inline]
pub fn affine_row_major(w: &[f32], bias: &[f32], x: &[f32], y: &mut [f32]) {
    assert_eq!(w.len(), y.len() * x.len(), "affine: weight shape differs");
    assert_eq!(bias.len(), y.len(), "affine: bias length differs");
    affine(w, bias, x, y);
}

crate::multiversioned! {
    fn affine(w: &[f32], bias: &[f32], x: &[f32], y: &mut [f32]) => affine_portable
}

#[inline(always)]
fn affine_portable(w: &[f32], bias: &[f32], x: &[f32], y: &mut [f32]) {
    let n = x.len();
    let head = n - n % LANES;
    let (x_head, x_tail) = x.split_at(head);
    for ((out, row), b) in y.iter_mut().zip(w.chunks_exact(n)).zip(bias) {
        let (row_head, row_tail) = row.split_at(head);
        let mut acc = [0.0f32; LANES];
        for (r, v) in row_head
            .as_chunks::<LANES>()
            .0
            .iter()
            .zip(x_head.as_chunks::<LANES>().0)
        {
            for k in 0..LANES {
                acc[k] += r[k] * v[k];
            }
        }
        let tail: f32 = row_tail.iter().zip(x_tail).map(|(r, v)| r * v).sum();
        *out = acc.iter().sum::<f32>() + tail + b;
    }
}

/// `sum(x[i]^2)` in f64 (the squares of f32 values are exact in f64), over independent
/// accumulators so that the adds do not wait on each other: the global gradient norm.
pub fn sum_of_squares(x: &[f32]) -> f64 {
    squares(x)
}

crate::multiversioned! {
    fn squares(x: &[f32]) -> f64 => squares_portable
}

#[inline(always)]
fn squares_portable(x: &[f32]) -> f64 {
    let (head, tail) = x.as_chunks::<LANES>();
    let mut acc = [0.0f64; LANES];
    for chunk in head {
        for k in 0..LANES {
            let v = f64::from(chunk[k]);
            acc[k] += v * v;
        }
    }
    let tail: f64 = tail.iter().map(|v| f64::from(*v) * f64::from(*v)).sum();
    acc.iter().sum::<f64>() + tail
}

/// Independent accumulators in the dot product, so that the adds do not wait on each other
/// (floating-point addition is not reassociated by the compiler).
const LANES: usize = 16;

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    #[test]
    fn gemm_matches_nalgebra_product_for_every_transpose() {
        let a = DMatrix::<f32>::from_fn(3, 7, |r, c| (r * 7 + c) as f32 * 0.1 - 1.0);
        let b = DMatrix::<f32>::from_fn(7, 2, |r, c| (r + 3 * c) as f32 * 0.2 - 0.5);
        let want = &a * &b;
        let mut c = DMatrix::<f32>::zeros(3, 2);
        gemm(1.0, MatRef::of(&a), MatRef::of(&b), 0.0, &mut c);
        assert!((c - &want).abs().max() < 1e-5);
        let at = a.transpose();
        let bt = b.transpose();
        let mut c = DMatrix::<f32>::from_element(3, 2, 1.0);
        gemm(2.0, MatRef::of(&at).t(), MatRef::of(&bt).t(), 1.0, &mut c);
        assert!((c - (want * 2.0).add_scalar(1.0)).abs().max() < 1e-5);
        let row_major: Vec<f32> = a.transpose().as_slice().to_vec();
        let mut c = DMatrix::<f32>::zeros(3, 2);
        gemm(
            1.0,
            MatRef::row_major(&row_major, 3, 7),
            MatRef::of(&b),
            0.0,
            &mut c,
        );
        assert!((c - &a * &b).abs().max() < 1e-5);
    }

    #[test]
    fn both_affine_kernels_agree_bit_for_bit() {
        // Rust does not contract a * b + c into an FMA, so the vector builds of the loop
        // compute exactly what the portable one does.
        let n = 67;
        let w: Vec<f32> = (0..5 * n).map(|i| (i as f32 * 0.37).sin()).collect();
        let x: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
        let bias = [0.1, 0.2, 0.3, 0.4, 0.5];
        let (mut a, mut b) = ([0.0; 5], [0.0; 5]);
        affine_row_major(&w, &bias, &x, &mut a);
        affine_portable(&w, &bias, &x, &mut b);
        assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits));
    }

    #[test]
    fn sum_of_squares_matches_a_serial_sum() {
        for n in [0usize, 1, 15, 16, 17, 1000, 67_586] {
            let x: Vec<f32> = (0..n).map(|i| (i as f32 * 0.01).sin() * 3.0).collect();
            let serial: f64 = x.iter().map(|v| f64::from(*v).powi(2)).sum();
            let got = sum_of_squares(&x);
            assert!((got - serial).abs() <= 1e-12 * serial.max(1.0), "n={n}");
            assert_eq!(got.to_bits(), squares_portable(&x).to_bits(), "n={n}");
        }
        assert!(sum_of_squares(&[f32::NAN, 1.0]).is_nan());
        assert_eq!(sum_of_squares(&[f32::INFINITY]), f64::INFINITY);
    }

    #[test]
    fn affine_matches_a_plain_loop() {
        for n in [1usize, 4, 8, 13, 64] {
            let w: Vec<f32> = (0..3 * n).map(|i| (i as f32).sin()).collect();
            let x: Vec<f32> = (0..n).map(|i| (i as f32).cos()).collect();
            let bias = [0.5, -0.5, 1.0];
            let mut y = [0.0; 3];
            affine_row_major(&w, &bias, &x, &mut y);
            for o in 0..3 {
                let want: f32 = bias[o] + (0..n).map(|i| w[o * n + i] * x[i]).sum::<f32>();
                assert!((y[o] - want).abs() < 1e-4, "n={n} o={o}");
            }
        }
    }
}
