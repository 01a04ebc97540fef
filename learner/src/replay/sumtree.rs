//! A sum tree and a min tree over the same leaves, for any number of leaves.
//!
//! Layout: the implicit binary tree of a bottom-up segment tree, leaves at `[n, 2n)` and
//! node `i` the parent of `2i` and `2i + 1`. For any `n` (not only powers of two) every
//! internal node has exactly two children and node 1 covers every leaf once. Prefix
//! descent visits the leaves in the tree's own order rather than index order, which is
//! all proportional sampling needs.
//!
//! Drift: an update recomputes each ancestor from its two children instead of adding a
//! delta, so a node is always the rounded sum of its current children and errors never
//! accumulate over updates.

/// Sums (f64) and minima of non-negative leaf values; empty leaves are 0 in the sum tree
/// and +inf in the min tree.
#[derive(Debug, Clone)]
pub struct SumMinTree {
    n: usize,
    sum: Vec<f64>,
    min: Vec<f64>,
}

impl SumMinTree {
    /// A tree of `n >= 1` empty leaves.
    pub fn new(n: usize) -> Self {
        assert!(n >= 1, "tree needs at least one leaf");
        Self {
            n,
            sum: vec![0.0; 2 * n],
            min: vec![f64::INFINITY; 2 * n],
        }
    }

    /// Number of leaves.
    pub fn leaves(&self) -> usize {
        self.n
    }

    /// Sets leaf `i` to `value` (finite, >= 0; checked by the caller).
    #[inline]
    pub fn set(&mut self, i: usize, value: f64) {
        debug_assert!(value.is_finite() && value >= 0.0);
        let mut node = i + self.n;
        self.sum[node] = value;
        self.min[node] = value;
        while node > 1 {
            node /= 2;
            let (l, r) = (2 * node, 2 * node + 1);
            self.sum[node] = self.sum[l] + self.sum[r];
            self.min[node] = self.min[l].min(self.min[r]);
        }
    }

    /// Value of leaf `i`.
    pub fn get(&self, i: usize) -> f64 {
        self.sum[i + self.n]
    }

    /// Sum of every leaf.
    pub fn total(&self) -> f64 {
        self.sum[1]
    }

    /// Smallest set leaf (+inf when none is set).
    pub fn min(&self) -> f64 {
        self.min[1]
    }

    /// The leaf where the running sum, in the tree's order, first exceeds `mass`
    /// (`0 <= mass < total`). Never returns a zero leaf while `total() > 0`.
    #[inline]
    pub fn find(&self, mut mass: f64) -> usize {
        let mut node = 1;
        while node < self.n {
            let (l, r) = (2 * node, 2 * node + 1);
            let left = self.sum[l];
            // Go right only when the mass is past the left subtree and the right one has
            // any weight: rounding can otherwise push `mass` onto an empty subtree.
            if mass >= left && self.sum[r] > 0.0 {
                mass -= left;
                node = r;
            } else {
                node = l;
            }
        }
        node - self.n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_common::seed::{self, Stream};
    use rand::RngExt;

    #[test]
    fn any_capacity_sums_and_mins_every_leaf() {
        for n in [1usize, 2, 3, 5, 7, 100, 1000, 1023, 1025] {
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
                hits[t.find(m as f64 + 0.5)] += 1;
            }
            for (i, h) in hits.iter().enumerate() {
                assert_eq!(*h, i + 1, "n={n} leaf {i}");
            }
        }
    }

    #[test]
    fn zero_leaves_are_never_found() {
        let mut t = SumMinTree::new(6);
        t.set(2, 1e-300);
        t.set(4, 3.0);
        for k in 0..1000 {
            let leaf = t.find(t.total() * k as f64 / 1000.0);
            assert!(leaf == 2 || leaf == 4);
        }
        // Mass at or past the total (rounding at the edge) still lands on a set leaf.
        assert!(t.get(t.find(t.total())) > 0.0);
        assert!(t.get(t.find(t.total() * 2.0)) > 0.0);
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
        let m = leaves.iter().cloned().fold(f64::INFINITY, f64::min);
        assert_eq!(t.min(), m);
    }
}
