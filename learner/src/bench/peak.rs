//! This CPU's own floating-point peak, the bound a train step's products are judged
//! against: a loop of independent multiply-adds that lives in registers, per SIMD level,
//! once with fused multiply-add (the peak of the machine) and once as a multiply and an
//! add (the peak of the kernels, which never fuse so that every level computes the same
//! bits).

use dqn_os::clock::thread_cpu_ns;
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Independent accumulators per loop: more than an FMA's latency times its ports, so that
/// the loop is bound by throughput, not by the chain of one accumulator. Their start and
/// the factors are hidden from the compiler (`x * a + b` from 1 stays at 1 in f32, a loop
/// it could otherwise fold away).
const CHAINS: usize = 12;

/// How a loop multiplies and adds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Op {
    /// One fused multiply-add instruction (2 FLOPs).
    Fma,
    /// A multiply, then an add (2 FLOPs in 2 instructions): what the kernels do.
    MulAdd,
}

/// One measured peak.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Peak {
    /// The SIMD level (`avx512f`, `avx2`, `sse2`).
    pub level: &'static str,
    /// How it multiplies and adds.
    pub op: Op,
    /// Median over blocks, in GFLOP/s of one thread's CPU time.
    pub gflops: f64,
}

/// One loop: `iters` rounds of [`CHAINS`] multiply-adds on `lanes`-wide vectors.
struct Kernel {
    level: &'static str,
    op: Op,
    lanes: usize,
    run: fn(u64) -> f32,
}

/// The loops this CPU can run.
fn kernels() -> Vec<Kernel> {
    let mut out = vec![Kernel {
        level: "sse2",
        op: Op::MulAdd,
        lanes: 4,
        run: portable::mul_add,
    }];
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            out.push(Kernel {
                level: "avx2",
                op: Op::Fma,
                lanes: 8,
                // SAFETY: AVX2 and FMA were detected just above.
                run: |n| unsafe { x86::avx2_fma(n) },
            });
            out.push(Kernel {
                level: "avx2",
                op: Op::MulAdd,
                lanes: 8,
                // SAFETY: AVX2 and FMA were detected just above.
                run: |n| unsafe { x86::avx2_mul_add(n) },
            });
        }
        if is_x86_feature_detected!("avx512f") {
            out.push(Kernel {
                level: "avx512f",
                op: Op::Fma,
                lanes: 16,
                // SAFETY: AVX-512F was detected just above.
                run: |n| unsafe { x86::avx512_fma(n) },
            });
            out.push(Kernel {
                level: "avx512f",
                op: Op::MulAdd,
                lanes: 16,
                // SAFETY: AVX-512F was detected just above.
                run: |n| unsafe { x86::avx512_mul_add(n) },
            });
        }
    }
    out
}

/// Measures every loop this CPU can run: `blocks` blocks of about `block` each, the
/// median block's rate; `interrupted` stops between blocks.
pub fn measure(blocks: usize, block: Duration, interrupted: impl Fn() -> bool) -> Vec<Peak> {
    let mut out = Vec::new();
    for k in kernels() {
        let mut iters = 1u64 << 10;
        let warm = Instant::now();
        while warm.elapsed() < block / 4 {
            black_box((k.run)(iters));
            iters = iters.saturating_mul(2);
        }
        let flops = iters as f64 * (CHAINS * k.lanes * 2) as f64;
        let mut rates = Vec::new();
        for _ in 0..blocks.max(1) {
            if interrupted() {
                return out;
            }
            let c0 = thread_cpu_ns();
            black_box((k.run)(black_box(iters)));
            let ns = thread_cpu_ns().saturating_sub(c0).max(1);
            rates.push(flops / ns as f64);
        }
        rates.sort_by(f64::total_cmp);
        out.push(Peak {
            level: k.level,
            op: k.op,
            gflops: rates[rates.len() / 2],
        });
    }
    out
}

/// The fastest peak of `op` measured.
pub fn best(peaks: &[Peak], op: Op) -> Option<&Peak> {
    peaks
        .iter()
        .filter(|p| p.op == op)
        .max_by(|a, b| a.gflops.total_cmp(&b.gflops))
}

/// FLOPs of one train step of two hidden layers of `width` on CartPole, batch `batch`,
/// counting the products only: three forward passes (the online network on `s`, the
/// target and the online network on `s'` for Double DQN) and a backward pass of two
/// products per layer (the weights' gradient and the input's), `2 * in * out` each.
pub fn train_step_flops(width: usize, batch: usize) -> f64 {
    let layers = [(4, width), (width, width), (width, 2)];
    let forward: usize = layers.iter().map(|(i, o)| 2 * i * o).sum();
    (5 * forward * batch) as f64
}

/// The loop the compilation target always has: a multiply and an add on 4-wide vectors
/// (SSE2, which every x86-64 has; plain arrays elsewhere).
mod portable {
    use super::CHAINS;
    use std::hint::black_box;

    #[cfg(target_arch = "x86_64")]
    pub fn mul_add(iters: u64) -> f32 {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is part of x86-64; these intrinsics only touch registers and `out`.
        unsafe {
            let (a, b) = (
                _mm_set1_ps(black_box(0.999_999)),
                _mm_set1_ps(black_box(1e-6)),
            );
            let mut acc = [_mm_set1_ps(black_box(1.0)); CHAINS];
            for _ in 0..iters {
                for x in &mut acc {
                    *x = _mm_add_ps(_mm_mul_ps(*x, a), b);
                }
            }
            let mut total = 0.0;
            for x in acc {
                let mut out = [0.0f32; 4];
                _mm_storeu_ps(out.as_mut_ptr(), x);
                total += out.iter().sum::<f32>();
            }
            total
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    pub fn mul_add(iters: u64) -> f32 {
        let (a, b) = (black_box(0.999_999f32), black_box(1e-6f32));
        let mut acc = [[black_box(1.0f32); 4]; CHAINS];
        for _ in 0..iters {
            for chain in &mut acc {
                for x in chain.iter_mut() {
                    *x = *x * a + b;
                }
            }
        }
        acc.iter().flatten().sum()
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::CHAINS;
    use std::arch::x86_64::*;
    use std::hint::black_box;

    /// Defines `unsafe fn $name(iters) -> f32`: [`CHAINS`] accumulators of `$vec`, each
    /// `x = $step(x, a, b)` for `iters` rounds, compiled with `$features`; returns the sum
    /// of every lane (so that nothing of the loop is dead).
    macro_rules! peak_loop {
        ($name:ident, $features:literal, $needs:literal, $vec:ty, $lanes:literal,
         $set1:ident, $store:ident, $step:expr) => {
            /// [`CHAINS`] accumulators, `iters` rounds.
            ///
            /// # Safety
            #[doc = concat!("The CPU must have ", $needs, ".")]
            #[target_feature(enable = $features)]
            pub unsafe fn $name(iters: u64) -> f32 {
                let (a, b) = ($set1(black_box(0.999_999)), $set1(black_box(1e-6)));
                let mut acc: [$vec; CHAINS] = [$set1(black_box(1.0)); CHAINS];
                let step = $step;
                for _ in 0..iters {
                    for x in &mut acc {
                        *x = step(*x, a, b);
                    }
                }
                let mut total = 0.0;
                for x in acc {
                    let mut out = [0.0f32; $lanes];
                    // SAFETY: `out` holds as many floats as one vector; the store is
                    // unaligned.
                    unsafe { $store(out.as_mut_ptr(), x) };
                    total += out.iter().sum::<f32>();
                }
                total
            }
        };
    }

    peak_loop!(
        avx2_fma,
        "avx2,fma",
        "AVX2 and FMA",
        __m256,
        8,
        _mm256_set1_ps,
        _mm256_storeu_ps,
        |x, a, b| _mm256_fmadd_ps(x, a, b)
    );
    peak_loop!(
        avx2_mul_add,
        "avx2,fma",
        "AVX2 and FMA",
        __m256,
        8,
        _mm256_set1_ps,
        _mm256_storeu_ps,
        |x, a, b| _mm256_add_ps(_mm256_mul_ps(x, a), b)
    );
    peak_loop!(
        avx512_fma,
        "avx512f",
        "AVX-512F",
        __m512,
        16,
        _mm512_set1_ps,
        _mm512_storeu_ps,
        |x, a, b| _mm512_fmadd_ps(x, a, b)
    );
    peak_loop!(
        avx512_mul_add,
        "avx512f",
        "AVX-512F",
        __m512,
        16,
        _mm512_set1_ps,
        _mm512_storeu_ps,
        |x, a, b| _mm512_add_ps(_mm512_mul_ps(x, a), b)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn train_step_flops_are_the_issues_count() {
        // 4-64-64-2: 2 * (256 + 4096 + 128) FLOPs per sample per forward, five of them.
        assert_eq!(train_step_flops(64, 64), (5 * 2 * 4480 * 64) as f64);
        assert!((train_step_flops(128, 64) / 1e6 - 10.98).abs() < 0.01);
    }

    #[test]
    fn every_loop_computes_the_same_sum_and_has_a_rate() {
        let peaks = measure(1, Duration::from_millis(4), || false);
        assert!(peaks.iter().any(|p| p.level == "sse2"));
        assert!(peaks.iter().all(|p| p.gflops > 0.0), "{peaks:?}");
        // Fused or not, 100 rounds of x * 0.999999 + 1e-6 from 1 leave every lane of every
        // chain at the same value, within rounding.
        let per_lane: Vec<f32> = kernels()
            .iter()
            .map(|k| (k.run)(100) / (k.lanes * CHAINS) as f32)
            .collect();
        for v in &per_lane {
            assert!((v / per_lane[0] - 1.0).abs() < 1e-4, "{per_lane:?}");
        }
    }
}
