//! `x^a` for many values at once: PER raises each batch's 64 new priorities to alpha and
//! its 64 drawn leaves' ratios to the smallest leaf to -beta. libm's `powf`, one call at a
//! time, was a large share of a whole sample + update at small buffers. [`powers`] computes `2^(a log2 x)` on vector lanes instead.
//!
//! Every lane does the same IEEE operations in the same order (no fused multiply-add, no
//! table), so a power is the same bits on every CPU level and in every position of a
//! batch: the sync engine stays deterministic. A normal result is within
//! `4 (1 + |a log2 x|)` epsilons of libm's, relative (the log's last-bit error grows with
//! the exponent of 2 it is scaled to; ~1e-15 for PER's priorities and weights, tested);
//! an input or result outside the normal range (0, inf, NaN, subnormal, overflow) is
//! handed to `powf` itself, so the edge cases are libm's exactly.

/// Values per vector step (four AVX2 vectors: enough independent chains to hide the
/// polynomials' latency); a shorter tail is padded to one.
const CHUNK: usize = 16;

/// Exponents of 2 beyond which the fast path hands over to `powf` (results then near the
/// ends of the normal range).
const MAX_EXP2: f64 = 1000.0;

/// Replaces each `x` of `values` by `x^a`.
pub fn powers(values: &mut [f64], a: f64) {
    if a == 0.0 {
        // powf(x, 0) is 1 for every x, NaN included.
        values.fill(1.0);
    } else if a != 1.0 {
        powers_at_level(values, a);
    }
}

/// `x^a` for one value, by the same arithmetic as [`powers`].
pub fn power(x: f64, a: f64) -> f64 {
    let mut v = [x];
    powers(&mut v, a);
    v[0]
}

dqn_nn::multiversioned! {
    fn powers_at_level(values: &mut [f64], a: f64) => powers_portable
}

#[inline(always)]
fn powers_portable(values: &mut [f64], a: f64) {
    let (head, tail) = values.as_chunks_mut::<CHUNK>();
    for chunk in head {
        powers_of_chunk(chunk, a);
    }
    if !tail.is_empty() {
        let mut padded = [1.0; CHUNK];
        padded[..tail.len()].copy_from_slice(tail);
        powers_of_chunk(&mut padded, a);
        tail.copy_from_slice(&padded[..tail.len()]);
    }
}

#[inline(always)]
fn powers_of_chunk(chunk: &mut [f64; CHUNK], a: f64) {
    let x = *chunk;
    let mut y = log2(&x);
    for v in &mut y {
        *v *= a;
    }
    *chunk = exp2(&y);
    // The fast path holds for a normal x and a result well inside the normal range (exp2
    // clamps its argument, which puts an out-of-range result outside it). Checked for the
    // whole chunk with compares that do not branch, so that the common case costs one
    // branch, not two per value.
    // `RangeInclusive::contains` is two compares joined by a branch.
    #[allow(clippy::manual_range_contains)]
    let fast =
        |x: f64, v: f64| (x >= f64::MIN_POSITIVE) & (x <= f64::MAX) & (v >= LOW) & (v <= HIGH);
    let all_fast = chunk
        .iter()
        .zip(&x)
        .fold(true, |all, (&v, &x)| all & fast(x, v));
    if !all_fast {
        for (v, &x) in chunk.iter_mut().zip(&x) {
            if !fast(x, *v) {
                *v = x.powf(a);
            }
        }
    }
}

/// `2^-(MAX_EXP2 - 1)` and `2^(MAX_EXP2 - 1)`: a result between them came from an
/// unclamped exponent.
const LOW: f64 = f64::from_bits((1023 - 999) << 52);
const HIGH: f64 = f64::from_bits((1023 + 999) << 52);

/// `x + MAGIC - MAGIC` rounds `|x| < 2^51` to the nearest integer, which the low bits of
/// `x + MAGIC` hold in two's complement.
const MAGIC: f64 = 6_755_399_441_055_744.0;
const MAGIC_BITS: u64 = 0x4338_0000_0000_0000;

/// `2 / (2k + 3)` for `k` in `0..=11`: `2 atanh(s) = 2s + s z (2/3 + 2z/5 + ...)`.
const ATANH_SERIES: [f64; 12] = {
    let mut c = [0.0; 12];
    let mut k = 0;
    while k < 12 {
        c[k] = 2.0 / (2 * k + 3) as f64;
        k += 1;
    }
    c
};

/// `1 / k!` for `k` in `0..=14`.
const INVERSE_FACTORIALS: [f64; 15] = {
    let mut c = [1.0; 15];
    let mut k = 1;
    while k < 15 {
        c[k] = c[k - 1] / k as f64;
        k += 1;
    }
    c
};

/// `log2(x)` of normal positive lanes (garbage otherwise, replaced by the caller):
/// `x = m 2^e` with `m` in `[sqrt(1/2), sqrt(2))`, `ln m = 2 atanh(s)`, `s = (m-1)/(m+1)`.
#[inline(always)]
fn log2(x: &[f64; CHUNK]) -> [f64; CHUNK] {
    const MANTISSA: u64 = (1 << 52) - 1;
    const ONE: u64 = 1023 << 52;
    let mut e = [0.0; CHUNK];
    let mut s = [0.0; CHUNK];
    for i in 0..CHUNK {
        let bits = x[i].to_bits();
        let m = f64::from_bits((bits & MANTISSA) | ONE);
        // The biased exponent as an f64, without an integer conversion (AVX2 has none).
        let biased = f64::from_bits(MAGIC_BITS | ((bits >> 52) & 0x7ff)) - MAGIC;
        let high = m > std::f64::consts::SQRT_2;
        let m = if high { m * 0.5 } else { m };
        e[i] = biased - if high { 1022.0 } else { 1023.0 };
        s[i] = (m - 1.0) / (m + 1.0);
    }
    let z = s.map(|s| s * s);
    // |s| <= 0.172, so z^12 is below an ulp.
    let mut p = [ATANH_SERIES[11]; CHUNK];
    for &c in ATANH_SERIES[..11].iter().rev() {
        for i in 0..CHUNK {
            p[i] = p[i] * z[i] + c;
        }
    }
    std::array::from_fn(|i| {
        let ln_m = 2.0 * s[i] + s[i] * (z[i] * p[i]);
        e[i] + ln_m * std::f64::consts::LOG2_E
    })
}

/// `2^y` of lanes clamped to `±MAX_EXP2`: `2^n e^(f ln 2)` with `n` the nearest integer.
#[inline(always)]
fn exp2(y: &[f64; CHUNK]) -> [f64; CHUNK] {
    let mut t = [0.0; CHUNK];
    let mut g = [0.0; CHUNK];
    for i in 0..CHUNK {
        let y = y[i].clamp(-MAX_EXP2, MAX_EXP2);
        t[i] = y + MAGIC;
        g[i] = (y - (t[i] - MAGIC)) * std::f64::consts::LN_2;
    }
    // e^g by Taylor to g^14 (|g| <= 0.347: the next term is below an ulp).
    let mut p = [INVERSE_FACTORIALS[14]; CHUNK];
    for &c in INVERSE_FACTORIALS[..14].iter().rev() {
        for i in 0..CHUNK {
            p[i] = p[i] * g[i] + c;
        }
    }
    std::array::from_fn(|i| {
        let n = t[i].to_bits().wrapping_sub(MAGIC_BITS);
        p[i] * f64::from_bits(n.wrapping_add(1023).wrapping_shl(52))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_rollout::seed::{self, Stream};
    use rand::RngExt;

    /// The stated bound on the relative error of `x^a`.
    fn error_bound(x: f64, a: f64) -> f64 {
        4.0 * (1.0 + (a * x.log2()).abs()) * f64::EPSILON
    }

    fn relative(got: f64, want: f64) -> f64 {
        ((got - want) / want).abs()
    }

    #[test]
    fn powers_match_libm_within_the_stated_error() {
        let mut rng = seed::rng(3, Stream::Replay, 0);
        let mut worst = 0.0f64;
        let mut worst_rel = 0.0f64;
        for _ in 0..2000 {
            let a = match rng.random_range(0..3) {
                0 => 0.6,
                1 => -rng.random_range(0.4..1.0),
                _ => rng.random_range(-3.0..3.0),
            };
            let xs: Vec<f64> = (0..37)
                .map(|_| rng.random::<f64>() * 10f64.powi(rng.random_range(-300..300)))
                .collect();
            let mut got = xs.clone();
            powers(&mut got, a);
            for (&x, &g) in xs.iter().zip(&got) {
                let want = x.powf(a);
                if want.is_normal() {
                    worst = worst.max(relative(g, want) / error_bound(x, a));
                    worst_rel = worst_rel.max(relative(g, want));
                } else {
                    assert_eq!(g.to_bits(), want.to_bits(), "{x}^{a}");
                }
            }
        }
        assert!(
            worst <= 1.0,
            "worst error {worst} of the bound ({worst_rel:e})"
        );
        assert!(worst > 0.0, "the fast path was never taken");
    }

    #[test]
    fn the_study_range_is_close_to_an_ulp() {
        // Priorities |TD| + eps to alpha, and leaf ratios to -beta.
        let mut worst = 0.0f64;
        for i in 0..100_000 {
            let x = 1e-6 + f64::from(i) * 1e-3;
            for a in [0.6, -0.4, -0.7, -1.0] {
                worst = worst.max(relative(power(x, a), x.powf(a)));
            }
        }
        assert!(worst < 4.0 * f64::EPSILON, "worst relative error {worst:e}");
    }

    #[test]
    fn edge_cases_are_libms() {
        let xs = [
            0.0,
            -0.0,
            f64::INFINITY,
            f64::NAN,
            -2.0,
            f64::MIN_POSITIVE / 8.0,
            f64::MAX,
            1e300,
            1e-300,
            1.0,
        ];
        for a in [0.0, 1.0, 0.6, -0.4, 2.0, -2.0] {
            let mut got = xs;
            powers(&mut got, a);
            for (&x, &g) in xs.iter().zip(&got) {
                let want = x.powf(a);
                let same = g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan());
                let close = want.is_normal() && relative(g, want) <= error_bound(x, a);
                assert!(same || close, "{x}^{a}: {g} against {want}");
            }
        }
    }

    #[test]
    fn every_level_and_position_gives_the_same_bits() {
        let mut rng = seed::rng(4, Stream::Replay, 0);
        let xs: Vec<f64> = (0..29).map(|_| rng.random_range(1e-6..50.0)).collect();
        let mut dispatched = xs.clone();
        powers(&mut dispatched, 0.6);
        let mut portable = xs.clone();
        powers_portable(&mut portable, 0.6);
        for (i, &x) in xs.iter().enumerate() {
            let one = power(x, 0.6);
            assert_eq!(one.to_bits(), dispatched[i].to_bits(), "x={x}");
            assert_eq!(one.to_bits(), portable[i].to_bits(), "x={x}");
        }
    }
}
