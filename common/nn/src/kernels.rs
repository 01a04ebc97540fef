//! Products for the network's narrow layers (the 4-wide input, the 2- or 3-wide output),
//! where a general GEMM spends more time packing and on edge cases than multiplying: no
//! packing, no allocation, the bias and the ReLU (or the ReLU's mask) applied as each
//! block of the result leaves the registers.
//!
//! Two forms cover those products:
//! - [`Broadcast`]: `C = A * B` where rows of `B` and `C` are contiguous and `A` is read
//!   one element at a time (any strides). A block of rows x 16 columns of `C` stays in
//!   registers while `k` runs; for results 16 or more wide whose `B` fits in L1 (read in
//!   place at a wide row stride, a larger `B` falls into a few cache sets and is fetched
//!   again for every block of rows: the wide hidden layers stay on the packing GEMM of
//!   [`crate::linalg`]).
//! - [`Dots`]: `C = A * Bt^T` where rows of `A` and of `Bt` are contiguous: one dot
//!   product per element, for results narrower than a vector (the action heads).
//!
//! Every element is one fused multiply-add chain in a fixed order (by `k` in
//! [`Broadcast`], by lane then a fixed tree in [`Dots`]), so the results are the same on
//! every SIMD level and whatever the blocking. On a CPU without FMA (none of the x86-64
//! CPUs of the last decade) the fused operation is computed in software: correct, and
//! much slower.

/// Columns of `C` per register block (one AVX-512 vector of f32).
pub const LANES: usize = 16;

/// Rows of `C` per register block of [`broadcast`].
const ROWS: usize = 6;

/// A read-only operand read one element at a time: `(r, c)` at `r * rs + c * cs`.
#[derive(Debug, Clone, Copy)]
pub struct Strided<'a> {
    /// The elements.
    pub data: &'a [f32],
    /// Distance between rows.
    pub rs: usize,
    /// Distance between columns.
    pub cs: usize,
}

/// What each element of `C` starts from.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// Zero.
    Zero,
    /// `bias[c]` for every row (a layer's bias, one per output unit).
    Bias(&'a [f32]),
}

/// What is applied to each element of `C` before it is stored.
#[derive(Debug, Clone, Copy)]
pub enum Finish<'a> {
    /// Nothing.
    Keep,
    /// `max(0, x)`: a hidden layer's activation.
    Relu,
    /// Zero where `act[r * ld + c] <= 0`: a gradient through the ReLU whose outputs are
    /// `act`.
    MaskedBy {
        /// The ReLU's outputs, laid out like `C`.
        act: &'a [f32],
        /// Their row stride.
        ld: usize,
    },
}

impl Finish<'_> {
    #[inline(always)]
    fn apply(&self, x: f32, r: usize, c: usize) -> f32 {
        match self {
            Self::Keep => x,
            Self::Relu => x.max(0.0),
            Self::MaskedBy { act, ld } => {
                if act[r * ld + c] > 0.0 {
                    x
                } else {
                    0.0
                }
            }
        }
    }
}

/// The shape of a product `C (m x n) = A (m x k) * B (k x n)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// Rows of `C` and `A`.
    pub m: usize,
    /// Columns of `C` and `B`.
    pub n: usize,
    /// Columns of `A`, rows of `B`.
    pub k: usize,
}

/// `C[r, c] = finish(start[c] + sum_k A[r, k] * B[k, c])` for `B` of row stride `ldb`,
/// contiguous along a row.
#[derive(Debug, Clone, Copy)]
pub struct Broadcast<'a> {
    /// The shape.
    pub dims: Dims,
    /// `A`, read one element at a time.
    pub a: Strided<'a>,
    /// `B`, row-major.
    pub b: &'a [f32],
    /// Row stride of `B`.
    pub ldb: usize,
    /// What each element starts from.
    pub start: Start<'a>,
    /// What is applied before storing.
    pub finish: Finish<'a>,
}

impl Broadcast<'_> {
    /// Writes the product into `c` (row stride `ldc`, contiguous along a row).
    ///
    /// # Panics
    /// If an operand is too short for its shape and strides (a programming error).
    pub fn run(&self, c: &mut [f32], ldc: usize) {
        let d = self.dims;
        if d.m == 0 || d.n == 0 {
            return;
        }
        let a = self.a;
        assert!(
            d.k == 0 || (d.m - 1) * a.rs + (d.k - 1) * a.cs < a.data.len(),
            "broadcast: A out of bounds"
        );
        assert!(
            d.k == 0 || (d.k - 1) * self.ldb + d.n <= self.b.len(),
            "broadcast: B out of bounds"
        );
        check_out(d, c, ldc, self.start, self.finish);
        broadcast(self, c, ldc);
    }
}

/// Checks `C`, the bias and the mask against the shape.
fn check_out(d: Dims, c: &[f32], ldc: usize, start: Start<'_>, finish: Finish<'_>) {
    assert!((d.m - 1) * ldc + d.n <= c.len(), "C out of bounds");
    if let Start::Bias(bias) = start {
        assert!(bias.len() >= d.n, "bias too short");
    }
    if let Finish::MaskedBy { act, ld } = finish {
        assert!((d.m - 1) * ld + d.n <= act.len(), "mask out of bounds");
    }
}

crate::multiversioned! {
    fn broadcast(p: &Broadcast<'_>, c: &mut [f32], ldc: usize) => broadcast_portable
}

#[inline(always)]
fn broadcast_portable(p: &Broadcast<'_>, c: &mut [f32], ldc: usize) {
    let d = p.dims;
    let full = d.n - d.n % LANES;
    for c0 in (0..full).step_by(LANES) {
        let mut r0 = 0;
        while r0 + ROWS <= d.m {
            tile::<ROWS>(p, r0, c0, c, ldc);
            r0 += ROWS;
        }
        match d.m - r0 {
            0 => {}
            1 => tile::<1>(p, r0, c0, c, ldc),
            2 => tile::<2>(p, r0, c0, c, ldc),
            3 => tile::<3>(p, r0, c0, c, ldc),
            4 => tile::<4>(p, r0, c0, c, ldc),
            _ => tile::<5>(p, r0, c0, c, ldc),
        }
    }
    // Columns past the last full vector: the same chain per element, one at a time.
    for r in 0..d.m {
        for col in full..d.n {
            let mut acc = match p.start {
                Start::Zero => 0.0,
                Start::Bias(bias) => bias[col],
            };
            for kk in 0..d.k {
                acc = p.a.data[r * p.a.rs + kk * p.a.cs].mul_add(p.b[kk * p.ldb + col], acc);
            }
            c[r * ldc + col] = p.finish.apply(acc, r, col);
        }
    }
}

/// One `R x LANES` block of `C` at `(r0, c0)`, kept in registers over all of `k`.
#[inline(always)]
fn tile<const R: usize>(p: &Broadcast<'_>, r0: usize, c0: usize, c: &mut [f32], ldc: usize) {
    let init: [f32; LANES] = match p.start {
        Start::Zero => [0.0; LANES],
        Start::Bias(bias) => lanes(&bias[c0..]),
    };
    let mut acc = [init; R];
    let (rs, cs, ldb) = (p.a.rs, p.a.cs, p.ldb);
    let a = p.a.data.as_ptr();
    let b = p.b.as_ptr();
    for kk in 0..p.dims.k {
        // SAFETY: `Broadcast::run` checked that A holds (m - 1) * rs + (k - 1) * cs + 1
        // and B (k - 1) * ldb + n elements; r0 + R <= m, kk < k and c0 + LANES <= n here.
        let bv: [f32; LANES] =
            unsafe { std::ptr::read_unaligned(b.add(kk * ldb + c0).cast::<[f32; LANES]>()) };
        for (rr, row) in acc.iter_mut().enumerate() {
            // SAFETY: as above.
            let av = unsafe { *a.add((r0 + rr) * rs + kk * cs) };
            for l in 0..LANES {
                row[l] = av.mul_add(bv[l], row[l]);
            }
        }
    }
    for (rr, row) in acc.iter().enumerate() {
        let r = r0 + rr;
        let out: &mut [f32; LANES] = (&mut c[r * ldc + c0..][..LANES])
            .try_into()
            .expect("a block of LANES");
        for l in 0..LANES {
            out[l] = p.finish.apply(row[l], r, c0 + l);
        }
    }
}

#[inline(always)]
fn lanes(s: &[f32]) -> [f32; LANES] {
    <[f32; LANES]>::try_from(&s[..LANES]).expect("a block of LANES")
}

/// `C[r, c] = finish(start[c] + dot(A[r, :], Bt[c, :]))` for `A` (`m x k`, row stride
/// `lda`) and `Bt` (`n x k`, row stride `ldbt`), both contiguous along a row.
#[derive(Debug, Clone, Copy)]
pub struct Dots<'a> {
    /// The shape.
    pub dims: Dims,
    /// `A`, row-major.
    pub a: &'a [f32],
    /// Row stride of `A`.
    pub lda: usize,
    /// `B` transposed, row-major.
    pub bt: &'a [f32],
    /// Row stride of `Bt`.
    pub ldbt: usize,
    /// What each element starts from.
    pub start: Start<'a>,
    /// What is applied before storing.
    pub finish: Finish<'a>,
}

impl Dots<'_> {
    /// Writes the product into `c` (row stride `ldc`, contiguous along a row).
    ///
    /// # Panics
    /// If an operand is too short for its shape and strides (a programming error).
    pub fn run(&self, c: &mut [f32], ldc: usize) {
        let d = self.dims;
        if d.m == 0 || d.n == 0 {
            return;
        }
        assert!(
            (d.m - 1) * self.lda + d.k <= self.a.len(),
            "dots: A out of bounds"
        );
        assert!(
            (d.n - 1) * self.ldbt + d.k <= self.bt.len(),
            "dots: Bt out of bounds"
        );
        check_out(d, c, ldc, self.start, self.finish);
        dots(self, c, ldc);
    }
}

crate::multiversioned! {
    fn dots(p: &Dots<'_>, c: &mut [f32], ldc: usize) => dots_portable
}

#[inline(always)]
fn dots_portable(p: &Dots<'_>, c: &mut [f32], ldc: usize) {
    let d = p.dims;
    for r in 0..d.m {
        let x = &p.a[r * p.lda..][..d.k];
        for col in 0..d.n {
            let y = &p.bt[col * p.ldbt..][..d.k];
            let init = match p.start {
                Start::Zero => 0.0,
                Start::Bias(bias) => bias[col],
            };
            c[r * ldc + col] = p.finish.apply(init + dot(x, y), r, col);
        }
    }
}

/// `sum x[i] * y[i]` over [`LANES`] fused chains, summed in a fixed tree.
#[inline(always)]
fn dot(x: &[f32], y: &[f32]) -> f32 {
    let (xh, xt) = x.as_chunks::<LANES>();
    let (yh, yt) = y.as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for (xv, yv) in xh.iter().zip(yh) {
        for l in 0..LANES {
            acc[l] = xv[l].mul_add(yv[l], acc[l]);
        }
    }
    for (l, (xv, yv)) in xt.iter().zip(yt).enumerate() {
        acc[l] = xv.mul_add(*yv, acc[l]);
    }
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for l in 0..width {
            acc[l] += acc[l + width];
        }
    }
    acc[0]
}

/// `dst[c * rows + r] = src[r * cols + c]`: a row-major `rows x cols` matrix into its
/// row-major transpose.
///
/// # Panics
/// If either slice is shorter than `rows * cols`.
pub fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    assert!(
        src.len() >= rows * cols && dst.len() >= rows * cols,
        "transpose: too short"
    );
    const B: usize = 8;
    for r0 in (0..rows).step_by(B) {
        for c0 in (0..cols).step_by(B) {
            for r in r0..(r0 + B).min(rows) {
                for c in c0..(c0 + B).min(cols) {
                    dst[c * rows + r] = src[r * cols + c];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, salt: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 + salt) * 0.37).sin()).collect()
    }

    /// f64 reference of `start + A * B` with A and B given by element functions.
    fn reference(
        d: Dims,
        a: impl Fn(usize, usize) -> f32,
        b: impl Fn(usize, usize) -> f32,
        bias: Option<&[f32]>,
    ) -> Vec<f64> {
        let mut out = vec![0.0f64; d.m * d.n];
        for r in 0..d.m {
            for c in 0..d.n {
                let mut s = bias.map_or(0.0, |b| f64::from(b[c]));
                for kk in 0..d.k {
                    s += f64::from(a(r, kk)) * f64::from(b(kk, c));
                }
                out[r * d.n + c] = s;
            }
        }
        out
    }

    fn close(got: &[f32], want: &[f64], what: &str) {
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let err = (f64::from(*g) - w).abs();
            assert!(
                err <= 1e-5 * (1.0 + w.abs()),
                "{what}: element {i}: {g} vs {w}"
            );
        }
    }

    #[test]
    fn broadcast_matches_the_reference_for_every_shape_and_epilogue() {
        for (m, n, k) in [
            (64, 64, 64),
            (7, 5, 3),
            (13, 37, 1),
            (6, 16, 64),
            (1, 1, 1),
            (64, 2, 64),
            (4, 64, 64),
        ] {
            let d = Dims { m, n, k };
            // A transposed in memory (column-major), B row-major with padding.
            let a = values(m * k, 1.0);
            let ldb = n + 3;
            let b = values(k * ldb, 2.0);
            let bias = values(n, 3.0);
            let want = reference(
                d,
                |r, kk| a[kk * m + r],
                |kk, c| b[kk * ldb + c],
                Some(&bias),
            );
            let mut c = vec![f32::NAN; m * n];
            let p = Broadcast {
                dims: d,
                a: Strided {
                    data: &a,
                    rs: 1,
                    cs: m,
                },
                b: &b,
                ldb,
                start: Start::Bias(&bias),
                finish: Finish::Keep,
            };
            p.run(&mut c, n);
            close(&c, &want, &format!("{m}x{n}x{k}"));
            let mut relu = vec![0.0; m * n];
            Broadcast {
                finish: Finish::Relu,
                ..p
            }
            .run(&mut relu, n);
            for (x, y) in relu.iter().zip(&c) {
                assert_eq!(*x, y.max(0.0));
            }
            let mut masked = vec![0.0; m * n];
            let finish = Finish::MaskedBy { act: &c, ld: n };
            Broadcast { finish, ..p }.run(&mut masked, n);
            for (x, y) in masked.iter().zip(&c) {
                assert_eq!(*x, if *y > 0.0 { *y } else { 0.0 });
            }
            // The portable build gives the same bits as the one chosen for this CPU.
            let mut portable = vec![0.0; m * n];
            broadcast_portable(&p, &mut portable, n);
            assert_eq!(
                portable.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                c.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn dots_match_the_reference_and_the_portable_build() {
        for (m, n, k) in [(64, 2, 64), (64, 3, 256), (5, 2, 7), (1, 1, 1), (9, 4, 17)] {
            let d = Dims { m, n, k };
            let a = values(m * k, 4.0);
            let bt = values(n * k, 5.0);
            let bias = values(n, 6.0);
            let want = reference(
                d,
                |r, kk| a[r * k + kk],
                |kk, c| bt[c * k + kk],
                Some(&bias),
            );
            let mut c = vec![f32::NAN; m * n];
            let p = Dots {
                dims: d,
                a: &a,
                lda: k,
                bt: &bt,
                ldbt: k,
                start: Start::Bias(&bias),
                finish: Finish::Keep,
            };
            p.run(&mut c, n);
            close(&c, &want, &format!("{m}x{n}x{k}"));
            let mut portable = vec![0.0; m * n];
            dots_portable(&p, &mut portable, n);
            assert_eq!(
                portable.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                c.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn transpose_swaps_rows_and_columns() {
        let src = values(13 * 9, 0.0);
        let mut dst = vec![0.0; 13 * 9];
        transpose(&src, 13, 9, &mut dst);
        for r in 0..13 {
            for c in 0..9 {
                assert_eq!(dst[c * 13 + r], src[r * 9 + c]);
            }
        }
    }

    #[test]
    #[should_panic(expected = "B out of bounds")]
    fn a_short_operand_is_caught_before_any_work() {
        let d = Dims { m: 2, n: 16, k: 2 };
        let mut c = vec![0.0; 32];
        let p = Broadcast {
            dims: d,
            a: Strided {
                data: &[0.0; 4],
                rs: 2,
                cs: 1,
            },
            b: &[0.0; 20],
            ldb: 16,
            start: Start::Zero,
            finish: Finish::Keep,
        };
        p.run(&mut c, 16);
    }
}
