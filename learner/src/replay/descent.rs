//! One level of a batch of sum-tree descents, [`LANES`] descents side by side.
//!
//! Each descent takes, at each node, the first non-zero child whose sum exceeds what the
//! children before it left of its mass, or, when rounding carried the mass past them all,
//! the last non-zero child with its whole sum. Without a branch on the data: the masses
//! left after each child, `m - s_0`, `m - s_0 - s_1`, ..., are computed in that order
//! (the same roundings as stopping at the child), and never grow, so the children they
//! leave non-negative are the ones passed over (`m - s < 0` exactly when `m < s`; an
//! empty child subtracts nothing). Counting them replaces a mispredicted exit per level,
//! and the next descent no longer waits.
//!
//! The count runs on one vector of f64 per child across the lanes. Left to itself the
//! compiler turned it into scalar code with the lanes' children gathered one by one; the
//! AVX2 version loads each node's cache line as two vectors and transposes them in
//! registers. Both do the same IEEE subtractions and compares, so they choose the same
//! children (tested).

use super::node::{FANOUT, Node};
use dqn_os::cache::prefetch;

/// What a descent fetches into the cache as it picks a child: the child's own children,
/// or what the caller keeps per leaf.
pub(super) trait Fetch {
    /// Starts loading entry `i` (nothing when there is none).
    fn fetch(&self, i: usize);
}

impl Fetch for [Node] {
    #[inline(always)]
    fn fetch(&self, i: usize) {
        if let Some(n) = self.get(i) {
            prefetch(n);
        }
    }
}

impl Fetch for dqn_wire::Records {
    #[inline(always)]
    fn fetch(&self, i: usize) {
        self.prefetch(i);
    }
}

/// Descents side by side: one AVX2 vector of f64.
const LANES: usize = 4;

/// For [`LANES`] descents: how many children each passed over, and the mass left after
/// the last of them (the mass itself when none).
type Count = ([u64; LANES], [f64; LANES]);

/// One level of every descent: each `node` of `level` becomes the child holding its
/// `mass` (a node of the level below, or a leaf under the last level), and the mass
/// becomes what is left within it; that child's entry in `below` (its own children, or
/// what the caller keeps per leaf), where it has one, is fetched into the cache.
pub(super) fn descend<F: Fetch + ?Sized>(
    level: &[Node],
    below: Option<&F>,
    masses: &mut [f64],
    nodes: &mut [usize],
) {
    #[cfg(target_arch = "x86_64")]
    if dqn_nn::simd::level() != dqn_nn::simd::Level::Portable {
        // SAFETY: the CPU has AVX2 (detected at run time), the only requirement of a
        // `target_feature` function.
        return unsafe { x86::descend(level, below, masses, nodes) };
    }
    descend_portable(level, below, masses, nodes);
}

/// [`descend`] without vector instructions.
fn descend_portable<F: Fetch + ?Sized>(
    level: &[Node],
    below: Option<&F>,
    masses: &mut [f64],
    nodes: &mut [usize],
) {
    each_group(masses, nodes, |mass, node| {
        let children = node.map(|n| &level[n]);
        let count = count_portable(children, *mass);
        advance(children, count, below, mass, node);
    });
}

/// Runs `step` on the descents [`LANES`] at a time, the last few padded with empty ones
/// at node 0 (which every level has).
#[inline(always)]
fn each_group(
    masses: &mut [f64],
    nodes: &mut [usize],
    mut step: impl FnMut(&mut [f64; LANES], &mut [usize; LANES]),
) {
    debug_assert_eq!(masses.len(), nodes.len());
    let (mass_lanes, mass_tail) = masses.as_chunks_mut::<LANES>();
    let (node_lanes, node_tail) = nodes.as_chunks_mut::<LANES>();
    for (mass, node) in mass_lanes.iter_mut().zip(node_lanes) {
        step(mass, node);
    }
    if !mass_tail.is_empty() {
        let (mut mass, mut node) = ([0.0; LANES], [0; LANES]);
        let n = mass_tail.len();
        mass[..n].copy_from_slice(mass_tail);
        node[..n].copy_from_slice(node_tail);
        step(&mut mass, &mut node);
        mass_tail.copy_from_slice(&mass[..n]);
        node_tail.copy_from_slice(&node[..n]);
    }
}

/// The count of the module's notes, one lane at a time.
#[inline(always)]
fn count_portable(children: [&Node; LANES], mass: [f64; LANES]) -> Count {
    let (mut left, mut kept, mut passed) = (mass, mass, [0u64; LANES]);
    for c in 0..FANOUT {
        for j in 0..LANES {
            left[j] -= children[j].0[c];
            let over = left[j] >= 0.0;
            kept[j] = if over { left[j] } else { kept[j] };
            passed[j] += u64::from(over);
        }
    }
    (passed, kept)
}

/// Moves each descent to the child its count chose, and fetches that child's children.
#[inline(always)]
fn advance<F: Fetch + ?Sized>(
    children: [&Node; LANES],
    (passed, kept): Count,
    below: Option<&F>,
    mass: &mut [f64; LANES],
    node: &mut [usize; LANES],
) {
    for j in 0..LANES {
        let (c, rest) = if passed[j] < FANOUT as u64 {
            (passed[j] as usize, kept[j])
        } else {
            past_the_end(&children[j].0)
        };
        (node[j], mass[j]) = (node[j] * FANOUT + c, rest);
        if let Some(b) = below {
            b.fetch(node[j]);
        }
    }
}

/// Where a mass that rounding carried past every child lands: the last non-zero child,
/// with its whole sum.
#[inline(always)]
fn past_the_end(children: &[f64; FANOUT]) -> (usize, f64) {
    let last = children.iter().rposition(|&s| s > 0.0).unwrap_or(0);
    (last, children[last])
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{FANOUT, Fetch, LANES, Node, past_the_end};
    use std::arch::x86_64::{
        __m256d, __m256i, _CMP_GE_OQ, _mm256_add_epi64, _mm256_blendv_pd, _mm256_castpd_si256,
        _mm256_castsi256_pd, _mm256_cmp_pd, _mm256_cmpeq_epi64, _mm256_load_pd, _mm256_loadu_pd,
        _mm256_loadu_si256, _mm256_movemask_pd, _mm256_permute2f128_pd, _mm256_set1_epi64x,
        _mm256_setzero_pd, _mm256_setzero_si256, _mm256_slli_epi64, _mm256_storeu_pd,
        _mm256_storeu_si256, _mm256_sub_epi64, _mm256_sub_pd, _mm256_unpackhi_pd,
        _mm256_unpacklo_pd,
    };

    const _: () = assert!(FANOUT == 8 && LANES == 4 && size_of::<usize>() == 8);

    /// [`super::descend`] on AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) fn descend<F: Fetch + ?Sized>(
        level: &[Node],
        below: Option<&F>,
        masses: &mut [f64],
        nodes: &mut [usize],
    ) {
        super::each_group(masses, nodes, |mass, node| step(level, below, mass, node));
    }

    /// One level of [`LANES`] descents: the count of the module's notes, the child it
    /// chose and the mass left on vectors, the rare descent past the end fixed up after.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn step<F: Fetch + ?Sized>(
        level: &[Node],
        below: Option<&F>,
        mass: &mut [f64; LANES],
        node: &mut [usize; LANES],
    ) {
        let children = node.map(|n| &level[n]);
        // SAFETY: the loads and stores below each touch LANES 8-byte values of an array
        // of LANES (a usize is 8 bytes here, asserted above).
        let (first, left) = unsafe {
            (
                _mm256_loadu_si256(node.as_ptr().cast::<__m256i>()),
                _mm256_loadu_pd(mass.as_ptr()),
            )
        };
        let (passed, kept) = count(children, left);
        let chosen = _mm256_add_epi64(_mm256_slli_epi64::<3>(first), passed);
        let past = _mm256_cmpeq_epi64(passed, _mm256_set1_epi64x(FANOUT as i64));
        // SAFETY: as above.
        unsafe {
            _mm256_storeu_si256(node.as_mut_ptr().cast::<__m256i>(), chosen);
            _mm256_storeu_pd(mass.as_mut_ptr(), kept);
        }
        let past = _mm256_movemask_pd(_mm256_castsi256_pd(past));
        if past != 0 {
            for j in (0..LANES).filter(|j| past & (1 << j) != 0) {
                let (c, rest) = past_the_end(&children[j].0);
                (node[j], mass[j]) = (node[j] - FANOUT + c, rest);
            }
        }
        if let Some(below) = below {
            node.iter().for_each(|&n| below.fetch(n));
        }
    }

    /// Children `4h..4h + 4` of the lanes' nodes, one vector per child across the lanes.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn across(children: [&Node; LANES], h: usize) -> [__m256d; 4] {
        // SAFETY: a Node is 64-byte aligned and holds FANOUT = 8 f64, so its halves are
        // 32-byte aligned runs of 4 f64 inside it, what an aligned load reads.
        let half = |j: usize| unsafe { _mm256_load_pd(children[j].0[4 * h..].as_ptr()) };
        let (a, b, c, d) = (half(0), half(1), half(2), half(3));
        let (ab_even, ab_odd) = (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b));
        let (cd_even, cd_odd) = (_mm256_unpacklo_pd(c, d), _mm256_unpackhi_pd(c, d));
        [
            _mm256_permute2f128_pd::<0x20>(ab_even, cd_even),
            _mm256_permute2f128_pd::<0x20>(ab_odd, cd_odd),
            _mm256_permute2f128_pd::<0x31>(ab_even, cd_even),
            _mm256_permute2f128_pd::<0x31>(ab_odd, cd_odd),
        ]
    }

    /// [`super::count_portable`] on one vector per child: the children passed over, and
    /// the mass left after the last of them.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn count(children: [&Node; LANES], mass: __m256d) -> (__m256i, __m256d) {
        let (mut left, mut kept, mut passed) = (mass, mass, _mm256_setzero_si256());
        let zero = _mm256_setzero_pd();
        let [c0, c1, c2, c3] = across(children, 0);
        let [c4, c5, c6, c7] = across(children, 1);
        for sums in [c0, c1, c2, c3, c4, c5, c6, c7] {
            left = _mm256_sub_pd(left, sums);
            let over = _mm256_cmp_pd::<_CMP_GE_OQ>(left, zero);
            kept = _mm256_blendv_pd(kept, left, over);
            // A true compare is all ones, -1 as an integer.
            passed = _mm256_sub_epi64(passed, _mm256_castpd_si256(over));
        }
        (passed, kept)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_rollout::seed::{self, Stream};
    use rand::RngExt;

    #[test]
    fn every_level_of_instructions_chooses_the_same_children() {
        let mut rng = seed::rng(3, Stream::Replay, 0);
        for len in [1usize, 2, 7, 300] {
            let level: Vec<Node> = (0..len)
                .map(|_| {
                    Node(std::array::from_fn(|_| match rng.random_range(0..4) {
                        0 => 0.0,
                        _ => rng.random::<f64>() * 10f64.powi(rng.random_range(-6..3)),
                    }))
                })
                .collect();
            for n in [1usize, 3, 4, 5, 64, 67] {
                let nodes: Vec<usize> = (0..n).map(|_| rng.random_range(0..len)).collect();
                // Masses inside, at and past each node's total.
                let masses: Vec<f64> = nodes
                    .iter()
                    .map(|&j| {
                        let total: f64 = level[j].0.iter().sum();
                        total * [rng.random::<f64>(), 0.0, 1.0, 1.5][rng.random_range(0..4)]
                    })
                    .collect();
                let (mut m1, mut n1) = (masses.clone(), nodes.clone());
                descend_portable::<[Node]>(&level, None, &mut m1, &mut n1);
                let (mut m2, mut n2) = (masses.clone(), nodes.clone());
                descend::<[Node]>(&level, None, &mut m2, &mut n2);
                assert_eq!(n1, n2, "len {len}, {n} descents");
                let bits = |m: &[f64]| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&m1), bits(&m2));
            }
        }
    }
}
