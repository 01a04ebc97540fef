//! A sum tree and a min tree over the same leaves, for any number of leaves.
//!
//! Each node has [`FANOUT`] children stored side by side, so a descent or an update
//! touches one or two cache lines per level and a tree over 10^6 leaves is 5 levels deep
//! (a binary tree is 20). Every level is padded to a whole number of nodes with empty
//! slots (0 in the sum tree, +inf in the min tree), which makes any capacity work. The
//! two trees share their leaves: a leaf of 0 is empty to the min tree, which keeps no
//! leaf array of its own (an update at a random leaf then misses in one array, not two).
//!
//! Drift: an update recomputes each sum ancestor from its children instead of adding a
//! delta, so a node is always the rounded sum of its current children and errors never
//! accumulate over updates. Minima are exact, so the min tree stops climbing as soon as
//! an ancestor's value does not change, and recomputes a node only when the child that
//! held its minimum grew.
//!
//! [`SumMinTree::find_each`] descends for a whole batch level by level, fetching each
//! sample's next node while it works on the others, so the misses of 64 descents overlap
//! instead of following one another (a mispredicted branch no longer holds back the next
//! descent's loads); each descent makes the same choices with the same arithmetic as one
//! descent at a time, so the same leaves are drawn.

use super::prefetch::prefetch;

/// A level of `len` nodes set to `value`, on huge pages where it spans any.
fn level(len: usize, value: f64) -> Vec<f64> {
    let mut v = Vec::with_capacity(len);
    super::pages::advise_huge(&v);
    v.resize(len, value);
    v
}

/// Children per node.
pub const FANOUT: usize = 16;

/// A leaf as the min tree sees it: 0 is empty.
#[inline]
fn as_min(leaf: f64) -> f64 {
    if leaf > 0.0 { leaf } else { f64::INFINITY }
}

/// Sums (f64) and minima of non-negative leaf values; a leaf of 0 counts as empty for the
/// minimum (it can never be drawn either).
#[derive(Debug, Clone)]
pub struct SumMinTree {
    n: usize,
    /// `sum[0]` holds the leaves; `sum[k][j]` is the sum of `sum[k - 1][j*F..(j+1)*F]`.
    sum: Vec<Vec<f64>>,
    /// `min[k - 1]` is level `k` of the min tree: `min[0][j]` is the smallest non-zero
    /// leaf of `sum[0][j*F..(j+1)*F]` (+inf if none), `min[k][j]` the smallest of
    /// `min[k - 1][j*F..(j+1)*F]`.
    min: Vec<Vec<f64>>,
}

impl SumMinTree {
    /// A tree of `n >= 1` empty leaves.
    pub fn new(n: usize) -> Self {
        assert!(n >= 1, "tree needs at least one leaf");
        let mut sum = Vec::new();
        let mut min = Vec::new();
        let mut len = n;
        loop {
            let padded = len.div_ceil(FANOUT) * FANOUT;
            sum.push(level(padded, 0.0));
            if sum.len() > 1 {
                min.push(level(padded, f64::INFINITY));
            }
            len = padded / FANOUT;
            if len == 1 {
                break;
            }
        }
        sum.push(vec![0.0]);
        min.push(vec![f64::INFINITY]);
        Self { n, sum, min }
    }

    /// Number of leaves.
    pub fn leaves(&self) -> usize {
        self.n
    }

    /// Sets leaf `i` to `value` (finite, >= 0; checked by the caller).
    #[inline]
    pub fn set(&mut self, i: usize, value: f64) {
        debug_assert!(i < self.n && value.is_finite() && value >= 0.0);
        let old = std::mem::replace(&mut self.sum[0][i], value);
        let mut node = i;
        for k in 1..self.sum.len() {
            let parent = node / FANOUT;
            let first = parent * FANOUT;
            let (below, above) = self.sum.split_at_mut(k);
            above[0][parent] = reduce(&below[k - 1][first..first + FANOUT], |a, b| a + b);
            node = parent;
        }
        self.set_min(i, old, value);
    }

    /// Sets several leaves (a later entry for the same leaf wins), recomputing each sum
    /// ancestor once however many of its leaves changed: the same tree as setting them
    /// one by one, with less work near the root. `dirty` is scratch space.
    pub fn set_many(
        &mut self,
        leaves: impl IntoIterator<Item = (usize, f64)>,
        dirty: &mut Vec<usize>,
    ) {
        dirty.clear();
        for (i, value) in leaves {
            debug_assert!(i < self.n && value.is_finite() && value >= 0.0);
            let old = std::mem::replace(&mut self.sum[0][i], value);
            self.set_min(i, old, value);
            dirty.push(i / FANOUT);
        }
        dirty.sort_unstable();
        dirty.dedup();
        for k in 1..self.sum.len() {
            let (below, above) = self.sum.split_at_mut(k);
            for &parent in dirty.iter() {
                let first = parent * FANOUT;
                above[0][parent] = reduce(&below[k - 1][first..first + FANOUT], |a, b| a + b);
            }
            for p in dirty.iter_mut() {
                *p /= FANOUT;
            }
            dirty.dedup();
        }
    }

    /// The min-tree half of [`Self::set`], once leaf `i` went from `old` to `new` in the
    /// sum tree. Leaves are never NaN (checked before they reach the tree), so plain
    /// compares give exact minima.
    #[inline]
    fn set_min(&mut self, i: usize, old: f64, new: f64) {
        let (mut old_child, mut new_child) = (as_min(old), as_min(new));
        let mut node = i;
        for k in 1..self.sum.len() {
            let parent = node / FANOUT;
            let current = self.min[k - 1][parent];
            let updated = if new_child <= current {
                new_child
            } else if old_child > current {
                // Neither the old nor the new value is this node's minimum.
                return;
            } else {
                // The child that held the minimum grew: look at all of them.
                let first = parent * FANOUT;
                if k == 1 {
                    reduce(&self.sum[0][first..first + FANOUT], |a, b| {
                        let (a, b) = (as_min(a), as_min(b));
                        if b < a { b } else { a }
                    })
                } else {
                    reduce(&self.min[k - 2][first..first + FANOUT], |a, b| {
                        if b < a { b } else { a }
                    })
                }
            };
            if updated == current {
                return;
            }
            self.min[k - 1][parent] = updated;
            (old_child, new_child) = (current, updated);
            node = parent;
        }
    }

    /// Value of leaf `i`.
    pub fn get(&self, i: usize) -> f64 {
        self.sum[0][i]
    }

    /// Sum of every leaf.
    pub fn total(&self) -> f64 {
        self.sum[self.sum.len() - 1][0]
    }

    /// Smallest non-zero leaf (+inf when there is none).
    pub fn min(&self) -> f64 {
        self.min[self.min.len() - 1][0]
    }

    /// For each mass in `masses` (`0 <= mass < total`), the leaf where the running sum,
    /// in leaf order, first exceeds it, into `leaves` (as long as `masses`, which is used
    /// up). Never a zero leaf while `total() > 0`: mass that rounding carries past the
    /// end lands on the last non-empty child.
    pub fn find_each(&self, masses: &mut [f64], leaves: &mut [usize]) {
        debug_assert_eq!(masses.len(), leaves.len());
        leaves.fill(0);
        let levels = &self.sum[..self.sum.len() - 1];
        for (depth, level) in levels.iter().enumerate().rev() {
            let below = depth.checked_sub(1).map(|d| levels[d].as_slice());
            descend(level, below, masses, leaves);
        }
    }
}

/// Descents side by side in [`descend`]: one vector of f64 lanes.
const LANES: usize = 4;

dqn_nn::multiversioned! {
    /// One level of every descent: each `node` of `level` becomes the child holding its
    /// `mass`, and the mass becomes what is left within it; the child's own children in
    /// `below` are fetched for the next level.
    fn descend(level: &[f64], below: Option<&[f64]>, masses: &mut [f64], nodes: &mut [usize])
        => descend_portable
}

#[inline(always)]
fn descend_portable(level: &[f64], below: Option<&[f64]>, masses: &mut [f64], nodes: &mut [usize]) {
    let (mass_lanes, mass_tail) = masses.as_chunks_mut::<LANES>();
    let (node_lanes, node_tail) = nodes.as_chunks_mut::<LANES>();
    for (mass, node) in mass_lanes.iter_mut().zip(node_lanes) {
        descend_lanes(level, below, mass, node);
    }
    if !mass_tail.is_empty() {
        // The last few descents padded with empty ones at node 0 (which every level has).
        let (mut mass, mut node) = ([0.0; LANES], [0; LANES]);
        let n = mass_tail.len();
        mass[..n].copy_from_slice(mass_tail);
        node[..n].copy_from_slice(node_tail);
        descend_lanes(level, below, &mut mass, &mut node);
        mass_tail.copy_from_slice(&mass[..n]);
        node_tail.copy_from_slice(&node[..n]);
    }
}

/// One level of [`LANES`] descents: which child of each `node` holds its `mass`, and the
/// mass left within it: the first non-zero child whose sum exceeds what the ones before
/// it left, or, when rounding carried the mass past them all, the last non-zero child
/// with its whole sum.
///
/// Without a branch on the data: the masses left after each child, `m - s_0`,
/// `m - s_0 - s_1`, ..., are computed in that order (the same roundings as stopping at the
/// child), and never grow, so the children they leave non-negative are the ones passed
/// over (`m - s < 0` exactly when `m < s`; an empty child subtracts nothing). Counting
/// them replaces a mispredicted exit per level, and the next descent no longer waits.
#[inline(always)]
fn descend_lanes(
    level: &[f64],
    below: Option<&[f64]>,
    mass: &mut [f64; LANES],
    node: &mut [usize; LANES],
) {
    let first = node.map(|n| n * FANOUT);
    let children: [&[f64; FANOUT]; LANES] = std::array::from_fn(|j| children_of(level, first[j]));
    let mut left = *mass;
    let mut kept = *mass;
    let mut passed = [0.0f64; LANES];
    for sums in (0..FANOUT).map(|c| children.map(|lane| lane[c])) {
        for j in 0..LANES {
            left[j] -= sums[j];
            let over = left[j] >= 0.0;
            kept[j] = if over { left[j] } else { kept[j] };
            passed[j] += if over { 1.0 } else { 0.0 };
        }
    }
    for j in 0..LANES {
        let (c, rest) = if passed[j] < FANOUT as f64 {
            (passed[j] as usize, kept[j])
        } else {
            past_the_end(children[j])
        };
        (node[j], mass[j]) = (first[j] + c, rest);
        fetch_children(below, node[j]);
    }
}

/// The children of the node whose first child is at `first`.
#[inline(always)]
fn children_of(level: &[f64], first: usize) -> &[f64; FANOUT] {
    level[first..first + FANOUT]
        .try_into()
        .expect("a node has FANOUT children")
}

/// Starts loading the children of `node` in `below`, if there is a level below.
#[inline(always)]
fn fetch_children(below: Option<&[f64]>, node: usize) {
    if let Some(below) = below {
        // A node's 128 bytes start anywhere within a cache line: up to 3 lines.
        let first = node * FANOUT;
        prefetch(&below[first]);
        prefetch(&below[first + FANOUT / 2]);
        prefetch(&below[first + FANOUT - 1]);
    }
}

/// Where a mass that rounding carried past every child lands: the last non-zero child,
/// with its whole sum.
#[inline(always)]
fn past_the_end(children: &[f64; FANOUT]) -> (usize, f64) {
    let last = children.iter().rposition(|&s| s > 0.0).unwrap_or(0);
    (last, children[last])
}

/// Pairwise reduction of one node's children: a dependency chain 4 deep instead of 16.
#[inline]
fn reduce(children: &[f64], op: impl Fn(f64, f64) -> f64) -> f64 {
    let mut v: [f64; FANOUT] = children.try_into().expect("a node has FANOUT children");
    let mut width = FANOUT;
    while width > 1 {
        width /= 2;
        for i in 0..width {
            v[i] = op(v[i], v[i + width]);
        }
    }
    v[0]
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_rollout::seed::{self, Stream};
    use rand::RngExt;

    /// One descent by [`SumMinTree::find_each`].
    fn find(t: &SumMinTree, mass: f64) -> usize {
        let mut leaf = [0];
        t.find_each(&mut [mass], &mut leaf);
        leaf[0]
    }

    /// The descent as it was written before `find_each`, one sample at a time with
    /// branches: the leaves drawn must not change.
    fn reference_find(t: &SumMinTree, mut mass: f64) -> usize {
        let mut node = 0;
        for level in t.sum[..t.sum.len() - 1].iter().rev() {
            let first = node * FANOUT;
            let children = &level[first..first + FANOUT];
            let mut chosen = None;
            let mut last_nonzero = 0;
            for (c, &s) in children.iter().enumerate() {
                if s > 0.0 {
                    last_nonzero = c;
                    if mass < s {
                        chosen = Some(c);
                        break;
                    }
                    mass -= s;
                }
            }
            let c = chosen.unwrap_or_else(|| {
                mass = children[last_nonzero];
                last_nonzero
            });
            node = first + c;
        }
        node
    }

    #[test]
    fn batched_descents_find_the_leaves_one_descent_at_a_time_finds() {
        let mut rng = seed::rng(5, Stream::Replay, 0);
        for n in [1usize, 15, 16, 17, 255, 4097, 70_000] {
            let mut t = SumMinTree::new(n);
            for i in 0..n {
                // Some leaves empty, the rest spread over many magnitudes.
                let v = if rng.random_range(0..5) == 0 {
                    0.0
                } else {
                    rng.random::<f64>() * 10f64.powi(rng.random_range(-8..4))
                };
                t.set(i, v);
            }
            let total = t.total();
            for _ in 0..200 {
                // Stratified as PER draws them, plus the edges rounding can reach.
                let mut masses: Vec<f64> = (0..64)
                    .map(|k| ((k as f64 + rng.random::<f64>()) * total / 64.0).min(total))
                    .collect();
                // Both in the vector lanes and in the tail after them (71 = 17 * 4 + 3).
                let edges = [0.0, total, total * (1.0 + 1e-15), total * 2.0];
                masses.extend(edges);
                masses.extend(&edges[1..]);
                let want: Vec<usize> = masses.iter().map(|&m| reference_find(&t, m)).collect();
                let mut got = vec![usize::MAX; masses.len()];
                t.find_each(&mut masses, &mut got);
                assert_eq!(got, want, "n={n}");
            }
        }
    }

    #[test]
    fn any_capacity_sums_and_mins_every_leaf() {
        for n in [1usize, 2, 3, 5, 7, 16, 17, 100, 255, 256, 257, 1000, 4097] {
            let mut t = SumMinTree::new(n);
            let mut want = 0.0;
            for i in 0..n {
                t.set(i, (i + 1) as f64);
                want += (i + 1) as f64;
            }
            assert_eq!(t.total(), want, "n={n}");
            assert_eq!(t.min(), 1.0);
            let mut hits = vec![0usize; n];
            // Every unit of mass maps to the leaf that owns it.
            for m in 0..(want as usize) {
                hits[find(&t, m as f64 + 0.5)] += 1;
            }
            for (i, h) in hits.iter().enumerate() {
                assert_eq!(*h, i + 1, "n={n} leaf {i}");
            }
        }
    }

    #[test]
    fn the_min_stays_exact_under_random_growth_and_shrinkage() {
        use rand::RngExt;
        let mut rng = dqn_rollout::seed::rng(9, dqn_rollout::seed::Stream::Replay, 0);
        for n in [1usize, 16, 17, 300, 5000] {
            let mut t = SumMinTree::new(n);
            let mut leaves = vec![f64::INFINITY; n];
            for step in 0..20_000 {
                let i = rng.random_range(0..n);
                // Mostly small moves, sometimes jumps, sometimes zero.
                let v = match step % 7 {
                    0 => 0.0,
                    1 => rng.random::<f64>() * 100.0,
                    _ => rng.random::<f64>(),
                };
                t.set(i, v);
                leaves[i] = v;
                // A leaf of 0 is empty to the minimum.
                let want = leaves
                    .iter()
                    .copied()
                    .filter(|&v| v > 0.0)
                    .fold(f64::INFINITY, f64::min);
                assert_eq!(t.min(), want, "n {n}, step {step}");
            }
        }
    }

    #[test]
    fn setting_many_leaves_at_once_gives_the_same_tree_as_one_by_one() {
        use rand::RngExt;
        let mut rng = dqn_rollout::seed::rng(4, dqn_rollout::seed::Stream::Replay, 0);
        let n = 3000;
        let (mut one, mut many) = (SumMinTree::new(n), SumMinTree::new(n));
        let mut dirty = Vec::new();
        for _ in 0..200 {
            // Repeats included: the later value must win in both.
            let batch: Vec<(usize, f64)> = (0..64)
                .map(|_| (rng.random_range(0..n), rng.random::<f64>()))
                .collect();
            for &(i, v) in &batch {
                one.set(i, v);
            }
            many.set_many(batch.iter().copied(), &mut dirty);
            assert_eq!(one.sum, many.sum);
            assert_eq!(one.min, many.min);
        }
    }

    #[test]
    fn zero_leaves_are_never_found() {
        let mut t = SumMinTree::new(40);
        t.set(2, 1e-300);
        t.set(4, 3.0);
        t.set(33, 0.5);
        for k in 0..1000 {
            let leaf = find(&t, t.total() * k as f64 / 1000.0);
            assert!([2, 4, 33].contains(&leaf), "{leaf}");
        }
        // Mass at or past the total (rounding at the edge) still lands on a set leaf.
        assert!(t.get(find(&t, t.total())) > 0.0);
        assert!(t.get(find(&t, t.total() * 2.0)) > 0.0);
    }

    #[test]
    fn no_drift_after_many_updates() {
        let n = 1000;
        let mut t = SumMinTree::new(n);
        let mut rng = seed::rng(1, Stream::Replay, 0);
        let mut leaves = vec![0.0; n];
        for _ in 0..200_000 {
            let i = rng.random_range(0..n);
            let v = rng.random::<f64>() * 10f64.powi(rng.random_range(-6..3));
            leaves[i] = v;
            t.set(i, v);
        }
        let exact: f64 = leaves.iter().sum();
        assert!((t.total() - exact).abs() <= 1e-12 * exact);
        let m = leaves
            .iter()
            .copied()
            .filter(|&v| v > 0.0)
            .fold(f64::INFINITY, f64::min);
        assert_eq!(t.min(), m);
    }
}
