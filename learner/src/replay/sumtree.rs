//! A sum tree and a min tree over the same leaves, for any number of leaves.
//!
//! Each node has [`FANOUT`] children stored side by side in one cache-line-aligned
//! [`Node`], so a descent or an update touches exactly one cache line per level, and a
//! tree over 10^6 leaves is 7 levels deep (a binary tree is 20). Eight children is where
//! a level's work (one subtraction per child, for every descent) and the number of
//! levels (one miss each) cost least together. Every level is padded to whole nodes with
//! empty slots (0 in the sum tree, +inf in the min tree), which makes any capacity work.
//! The two trees share their leaves: a leaf of 0 is empty to the min tree, which keeps no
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

use super::descent::{Fetch, descend};
use super::node::{FANOUT, Node};
use dqn_os::cache::prefetch;

/// A level of `len` nodes with every child set to `value`, on huge pages where it spans
/// any.
fn level(len: usize, value: f64) -> Vec<Node> {
    let mut v = Vec::with_capacity(len);
    super::pages::advise_huge(&v);
    v.resize(len, Node([value; FANOUT]));
    v
}

/// A leaf as the min tree sees it: 0 is empty.
#[inline]
fn as_min(leaf: f64) -> f64 {
    if leaf > 0.0 { leaf } else { f64::INFINITY }
}

/// The smaller of two values that are never NaN.
#[inline]
fn smaller(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// Sums (f64) and minima of non-negative leaf values; a leaf of 0 counts as empty for the
/// minimum (it can never be drawn either).
#[derive(Debug, Clone)]
pub struct SumMinTree {
    n: usize,
    /// `sum[0]` holds the leaves, leaf `i` as child `i % F` of node `i / F`; child `c` of
    /// node `j` in `sum[k]` is the sum of node `j*F + c`'s children in `sum[k - 1]`. The
    /// last level is one node.
    sum: Vec<Vec<Node>>,
    /// `min[k - 1]` is level `k` of the min tree, shaped like `sum[k]`: child `c` of node
    /// `j` is the smallest non-zero leaf under that child of `sum[k]` (+inf if none).
    min: Vec<Vec<Node>>,
    /// Sum of the root node's children.
    total: f64,
    /// Smallest non-zero leaf (+inf if none).
    min_leaf: f64,
}

impl SumMinTree {
    /// A tree of `n >= 1` empty leaves.
    pub fn new(n: usize) -> Self {
        assert!(n >= 1, "tree needs at least one leaf");
        let mut sum = Vec::new();
        let mut min = Vec::new();
        let mut len = n.div_ceil(FANOUT);
        loop {
            sum.push(level(len, 0.0));
            if sum.len() > 1 {
                min.push(level(len, f64::INFINITY));
            }
            if len == 1 {
                break;
            }
            len = len.div_ceil(FANOUT);
        }
        Self {
            n,
            sum,
            min,
            total: 0.0,
            min_leaf: f64::INFINITY,
        }
    }

    /// Number of leaves.
    pub fn leaves(&self) -> usize {
        self.n
    }

    /// Sets leaf `i` to `value` (finite, >= 0; checked by the caller).
    #[inline]
    pub fn set(&mut self, i: usize, value: f64) {
        debug_assert!(i < self.n && value.is_finite() && value >= 0.0);
        let old = std::mem::replace(&mut self.sum[0][i / FANOUT].0[i % FANOUT], value);
        let mut node = i / FANOUT;
        for k in 1..self.sum.len() {
            let (below, above) = self.sum.split_at_mut(k);
            above[0][node / FANOUT].0[node % FANOUT] = total_of(&below[k - 1][node]);
            node /= FANOUT;
        }
        self.total = total_of(&self.sum[self.sum.len() - 1][0]);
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
            let old = std::mem::replace(&mut self.sum[0][i / FANOUT].0[i % FANOUT], value);
            self.set_min(i, old, value);
            // A batch drawn by stratified sampling comes in leaf order: most repeats are
            // neighbours, and the list is already sorted.
            if dirty.last() != Some(&(i / FANOUT)) {
                dirty.push(i / FANOUT);
            }
        }
        if !dirty.is_sorted() {
            dirty.sort_unstable();
            dirty.dedup();
        }
        for k in 1..self.sum.len() {
            let (below, above) = self.sum.split_at_mut(k);
            let mut kept = 0;
            for d in 0..dirty.len() {
                let node = dirty[d];
                above[0][node / FANOUT].0[node % FANOUT] = total_of(&below[k - 1][node]);
                // The parents of a sorted list, sorted and without repeats, in place.
                let parent = node / FANOUT;
                if kept == 0 || dirty[kept - 1] != parent {
                    dirty[kept] = parent;
                    kept += 1;
                }
            }
            dirty.truncate(kept);
        }
        self.total = total_of(&self.sum[self.sum.len() - 1][0]);
    }

    /// The min-tree half of [`Self::set`], once leaf `i` went from `old` to `new` in the
    /// sum tree. Leaves are never NaN (checked before they reach the tree), so plain
    /// compares give exact minima.
    #[inline(always)]
    fn set_min(&mut self, i: usize, old: f64, new: f64) {
        let (mut old_child, mut new_child) = (as_min(old), as_min(new));
        // `node` is the node of level `k - 1` whose minimum may have changed.
        let mut node = i / FANOUT;
        for k in 1..=self.sum.len() {
            let current = if k < self.sum.len() {
                self.min[k - 1][node / FANOUT].0[node % FANOUT]
            } else {
                self.min_leaf
            };
            let updated = if new_child <= current {
                new_child
            } else if old_child > current {
                // Neither the old nor the new value is this node's minimum.
                return;
            } else if k == 1 {
                // The child that held the minimum grew: look at all of them.
                reduce(&self.sum[0][node].0.map(as_min), smaller)
            } else {
                reduce(&self.min[k - 2][node].0, smaller)
            };
            if updated == current {
                return;
            }
            if k < self.sum.len() {
                self.min[k - 1][node / FANOUT].0[node % FANOUT] = updated;
            } else {
                self.min_leaf = updated;
            }
            (old_child, new_child) = (current, updated);
            node /= FANOUT;
        }
    }

    /// Starts loading the min-tree nodes that updates of `leaves` will read first (the
    /// sum tree's are where the descent that drew them left them), so that their misses
    /// overlap with whatever the caller does before [`Self::set_many`].
    pub fn prefetch_updates(&self, leaves: &[usize]) {
        if let Some(lowest) = self.min.first() {
            for &i in leaves {
                prefetch(&lowest[i / (FANOUT * FANOUT)]);
            }
        }
    }

    /// Value of leaf `i`.
    #[inline]
    pub fn get(&self, i: usize) -> f64 {
        self.sum[0][i / FANOUT].0[i % FANOUT]
    }

    /// Sum of every leaf.
    pub fn total(&self) -> f64 {
        self.total
    }

    /// Smallest non-zero leaf (+inf when there is none).
    pub fn min(&self) -> f64 {
        self.min_leaf
    }

    /// For each mass in `masses` (`0 <= mass < total`), the leaf where the running sum,
    /// in leaf order, first exceeds it, into `leaves` (as long as `masses`, which is used
    /// up). Never a zero leaf while `total() > 0`: mass that rounding carries past the
    /// end lands on the last non-empty child.
    pub fn find_each(&self, masses: &mut [f64], leaves: &mut [usize]) {
        self.find_each_fetching::<[Node]>(masses, leaves, None);
    }

    /// [`Self::find_each`], starting to load each found leaf's entry of `data` (entry `i`
    /// for leaf `i`, e.g. the stored transitions of a buffer not yet full; a leaf without
    /// one is fetched from nowhere) into the cache as soon as the leaf is known, so that
    /// the caller's reads of them overlap with the rest of the batch's descents.
    pub(super) fn find_each_fetching<F: Fetch + ?Sized>(
        &self,
        masses: &mut [f64],
        leaves: &mut [usize],
        data: Option<&F>,
    ) {
        debug_assert_eq!(masses.len(), leaves.len());
        leaves.fill(0);
        for (depth, level) in self.sum.iter().enumerate().rev() {
            match depth.checked_sub(1) {
                Some(d) => descend(level, Some(&self.sum[d][..]), masses, leaves),
                None => descend(level, data, masses, leaves),
            }
        }
    }
}

/// The sum of one node's children, by [`reduce`]'s pairs: written out, so that the first
/// step is one vector addition.
#[inline(always)]
fn total_of(node: &Node) -> f64 {
    const _: () = assert!(FANOUT == 8);
    let v = &node.0;
    let quads: [f64; 4] = std::array::from_fn(|i| v[i] + v[i + 4]);
    let pairs = [quads[0] + quads[2], quads[1] + quads[3]];
    pairs[0] + pairs[1]
}

/// Pairwise reduction of one node's children: a dependency chain 3 deep instead of 8.
#[inline]
fn reduce(children: &[f64; FANOUT], op: impl Fn(f64, f64) -> f64) -> f64 {
    let mut v = *children;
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
        for level in t.sum.iter().rev() {
            let children = &level[node].0;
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
            node = node * FANOUT + c;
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
            // Repeats included: the later value must win in both. Half the batches in
            // leaf order, as stratified sampling draws them.
            let mut batch: Vec<(usize, f64)> = (0..64)
                .map(|_| (rng.random_range(0..n), rng.random::<f64>()))
                .collect();
            if rng.random_bool(0.5) {
                batch.sort_by_key(|&(i, _)| i);
            }
            for &(i, v) in &batch {
                one.set(i, v);
            }
            many.set_many(batch.iter().copied(), &mut dirty);
            assert_eq!(one.sum, many.sum);
            assert_eq!(one.min, many.min);
        }
    }

    #[test]
    fn a_node_total_is_the_pairwise_reduction() {
        let mut rng = seed::rng(6, Stream::Replay, 0);
        for _ in 0..1000 {
            let node = Node(std::array::from_fn(|_| {
                rng.random::<f64>() * 10f64.powi(rng.random_range(-9..9))
            }));
            assert_eq!(
                total_of(&node).to_bits(),
                reduce(&node.0, |a, b| a + b).to_bits()
            );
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
