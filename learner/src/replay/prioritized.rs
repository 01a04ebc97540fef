//! Proportional prioritized experience replay (Schaul et al., 2016).
//!
//! `P(i) = p_i^alpha / sum_k p_k^alpha` with `p_i = |TD_i| + eps`; new transitions enter at
//! the largest priority seen so far; a batch is drawn by stratified sampling (one draw in
//! each of `size` equal slices of the total mass); importance weights are
//! `w_i = (N P(i))^-beta / max_j w_j`, the max over the whole buffer (from the min tree),
//! and beta is annealed linearly from `beta0` to 1 over the run.

use super::powers::{power, powers};
use super::{Batch, ReplayError, ReplaySnapshot, Ring, SumMinTree};
use dqn_rollout::seed::Rng;
use dqn_wire::{Record, RecordLayout, Transition};
use rand::RngExt;

/// Where a new transition's priority comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "app", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum InitialPriority {
    /// The largest priority seen so far (Schaul et al.): every new transition is drawn
    /// soon, whatever it holds.
    #[default]
    Max,
    /// Its |TD error| under the acting network, computed by whoever stepped the env (the
    /// actors, as in Ape-X; the sync engine's own stepper), capped at the largest
    /// priority seen. Transitions an actor sent unscored start at the largest.
    Actor,
}

/// PER hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PerParams {
    /// Priority exponent: 0 is uniform, 1 fully proportional.
    pub alpha: f64,
    /// Importance-sampling exponent at the start of the run (annealed to 1).
    pub beta0: f64,
    /// Added to |TD| so that no transition's priority is zero.
    pub eps: f64,
    /// Where a new transition's priority comes from.
    #[serde(default)]
    pub initial_priority: InitialPriority,
}

impl Default for PerParams {
    fn default() -> Self {
        Self {
            alpha: 0.6,
            beta0: 0.4,
            eps: 1e-6,
            initial_priority: InitialPriority::Max,
        }
    }
}

impl PerParams {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), ReplayError> {
        if !(0.0..=1.0).contains(&self.alpha) {
            return Err(ReplayError::BadParams(format!(
                "alpha {} must be in [0, 1]",
                self.alpha
            )));
        }
        if !(0.0..=1.0).contains(&self.beta0) {
            return Err(ReplayError::BadParams(format!(
                "beta0 {} must be in [0, 1]",
                self.beta0
            )));
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(ReplayError::BadParams(format!(
                "eps {} must be > 0",
                self.eps
            )));
        }
        Ok(())
    }
}

/// Proportional prioritized replay over a ring buffer.
#[derive(Debug, Clone)]
pub struct Prioritized {
    pub(super) ring: Ring,
    tree: SumMinTree,
    params: PerParams,
    beta: f64,
    /// Largest raw priority `|TD| + eps` seen, given to new transitions.
    max_priority: f64,
    /// `max_priority^alpha`, what a new transition's leaf is set to.
    max_leaf: f64,
    /// Scratch for batched tree updates.
    dirty: Vec<usize>,
    /// Scratch for the masses a batch's descents look for.
    masses: Vec<f64>,
    /// Scratch for a batch's powers (new leaves, weights).
    scratch: Vec<f64>,
}

impl Prioritized {
    /// Slots, priorities and the running maximum, for checkpoints.
    pub fn snapshot(&self) -> ReplaySnapshot {
        ReplaySnapshot {
            priorities: (0..self.ring.len()).map(|i| self.tree.get(i)).collect(),
            max_priority: self.max_priority,
            ..self.ring.snapshot()
        }
    }

    /// Replaces the contents with a snapshot's, priorities checked like updates.
    pub fn restore(&mut self, s: &ReplaySnapshot) -> Result<(), ReplayError> {
        if s.priorities.len() != s.transitions.len() {
            return Err(ReplayError::BadSnapshot(format!(
                "{} priorities for {} transitions",
                s.priorities.len(),
                s.transitions.len()
            )));
        }
        if let Some((index, &value)) = s
            .priorities
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.is_finite() && **p >= 0.0))
        {
            return Err(ReplayError::BadPriority { index, value });
        }
        if !(s.max_priority.is_finite() && s.max_priority > 0.0) {
            return Err(ReplayError::BadSnapshot(format!(
                "max priority {} is not > 0",
                s.max_priority
            )));
        }
        self.ring.restore(s)?;
        self.tree = SumMinTree::new(self.ring.capacity);
        for (i, &p) in s.priorities.iter().enumerate() {
            self.tree.set(i, p);
        }
        self.max_priority = s.max_priority;
        self.max_leaf = power(s.max_priority, self.params.alpha);
        Ok(())
    }

    /// A buffer of `capacity` transitions of `layout`.
    pub fn new(
        capacity: usize,
        layout: RecordLayout,
        params: PerParams,
    ) -> Result<Self, ReplayError> {
        params.validate()?;
        Ok(Self {
            ring: Ring::new(capacity, layout)?,
            tree: SumMinTree::new(capacity),
            params,
            beta: params.beta0,
            max_priority: 1.0,
            max_leaf: 1.0,
            dirty: Vec::new(),
            masses: Vec::new(),
            scratch: Vec::new(),
        })
    }

    /// Makes room for priority updates of `batch` slots, so that they never allocate.
    pub fn reserve(&mut self, batch: usize) {
        self.dirty.reserve(batch);
        self.masses.reserve(batch);
        self.scratch.reserve(batch);
    }

    /// Stores one transition at the current maximum priority.
    pub fn push(&mut self, t: &Transition) {
        let slot = self.ring.push(t);
        self.tree.set(slot, self.max_leaf);
    }

    /// Stores a copy of one record (of the buffer's layout) at the current maximum
    /// priority.
    pub fn push_record(&mut self, r: Record<'_>) {
        let slot = self.ring.push_record(r);
        self.tree.set(slot, self.max_leaf);
    }

    /// Stores one transition at the priority its actor scored, `t.priority + eps`, at
    /// most the current maximum: an actor can lower where its transitions start, never
    /// raise them above what the learner's own TD errors have reached. The score was
    /// validated (finite, >= 0) when it was received.
    pub fn push_scored(&mut self, r: Record<'_>) {
        let slot = self.ring.push_record(r);
        let raw = (f64::from(r.priority()) + self.params.eps).min(self.max_priority);
        let leaf = if raw < self.max_priority {
            power(raw, self.params.alpha)
        } else {
            self.max_leaf
        };
        self.tree.set(slot, leaf);
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.ring.len() == 0
    }

    /// Current importance-sampling exponent.
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Sets beta to `beta0 + (1 - beta0) * fraction` (fraction clamped to [0, 1]).
    pub fn set_progress(&mut self, fraction: f64) {
        let f = fraction.clamp(0.0, 1.0);
        self.beta = self.params.beta0 + (1.0 - self.params.beta0) * f;
    }

    /// `P(i)` for slot `i`.
    pub fn probability(&self, i: usize) -> f64 {
        self.tree.get(i) / self.tree.total()
    }

    /// Sets the raw priority of slot `index` (stored as `priority^alpha`).
    pub fn set_priority(&mut self, index: usize, priority: f64) -> Result<(), ReplayError> {
        if index >= self.ring.len() {
            return Err(ReplayError::BadIndex {
                index,
                len: self.ring.len(),
            });
        }
        if !(priority.is_finite() && priority >= 0.0) {
            return Err(ReplayError::BadPriority {
                index,
                value: priority,
            });
        }
        if priority > self.max_priority {
            self.max_priority = priority;
            self.max_leaf = power(priority, self.params.alpha);
        }
        self.tree.set(index, power(priority, self.params.alpha));
        Ok(())
    }

    /// Sets `p_i = |td_i| + eps` for each sampled slot. Refuses NaN or infinite TD errors
    /// before changing anything.
    pub fn update_priorities(&mut self, indices: &[usize], td: &[f32]) -> Result<(), ReplayError> {
        if let Some((k, v)) = td.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ReplayError::BadPriority {
                index: indices.get(k).copied().unwrap_or(k),
                value: f64::from(*v),
            });
        }
        let len = self.ring.len();
        if let Some(&index) = indices.iter().find(|&&i| i >= len) {
            return Err(ReplayError::BadIndex { index, len });
        }
        self.tree.prefetch_updates(indices);
        let (eps, alpha) = (self.params.eps, self.params.alpha);
        let leaves = &mut self.scratch;
        leaves.clear();
        leaves.extend(td.iter().map(|&d| f64::from(d.abs()) + eps));
        let largest = leaves.iter().copied().fold(0.0, f64::max);
        if largest > self.max_priority {
            self.max_priority = largest;
            self.max_leaf = power(largest, alpha);
        }
        powers(leaves, alpha);
        self.tree.set_many(
            indices.iter().copied().zip(leaves.iter().copied()),
            &mut self.dirty,
        );
        Ok(())
    }

    /// Draws `size` transitions by stratified proportional sampling, with their weights.
    pub fn sample(&mut self, size: usize, rng: &mut Rng, out: &mut Batch) -> bool {
        out.clear(self.ring.layout());
        let n = self.ring.len();
        let total = self.tree.total();
        if size == 0 || size > n || total <= 0.0 {
            return false;
        }
        let segment = total / size as f64;
        self.masses.clear();
        self.masses
            .extend((0..size).map(|k| ((k as f64 + rng.random::<f64>()) * segment).min(total)));
        out.indices.resize(size, 0);
        // The transitions' misses overlap with the last descents and the weights'
        // arithmetic.
        self.tree
            .find_each_fetching(&mut self.masses, &mut out.indices, Some(self.ring.slots()));
        // max_j w_j = (N * P_min)^-beta; so w_i / max_j w_j = (p_i / p_min)^-beta.
        let p_min = self.tree.min();
        let ratios = &mut self.scratch;
        ratios.clear();
        ratios.extend(out.indices.iter().map(|&slot| self.tree.get(slot) / p_min));
        powers(ratios, -self.beta);
        out.weights.extend(ratios.iter().map(|&w| w as f32));
        out.transitions.gather(self.ring.slots(), &out.indices);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{test_layout, transition};
    use dqn_rollout::seed::{self, Stream};
    use dqn_wire::Records;

    fn filled(capacity: usize, priorities: &[f64], params: PerParams) -> Prioritized {
        let mut p = Prioritized::new(capacity, test_layout(), params).expect("buffer");
        for (i, &pr) in priorities.iter().enumerate() {
            p.push(&transition(i as f32));
            p.set_priority(i, pr).expect("priority");
        }
        p
    }

    /// Pearson chi-square of observed counts against expected probabilities.
    fn chi_square(counts: &[usize], probs: &[f64]) -> f64 {
        let n: usize = counts.iter().sum();
        counts
            .iter()
            .zip(probs)
            .map(|(&c, &p)| {
                let e = p * n as f64;
                (c as f64 - e).powi(2) / e
            })
            .sum()
    }

    #[test]
    fn sampled_frequencies_match_p_i() {
        let pri = [1.0, 2.0, 3.0, 4.0, 0.5, 8.0, 1.5];
        let params = PerParams {
            alpha: 0.6,
            ..PerParams::default()
        };
        let mut p = filled(7, &pri, params);
        let probs: Vec<f64> = (0..7).map(|i| p.probability(i)).collect();
        let powered: Vec<f64> = pri.iter().map(|v: &f64| v.powf(0.6)).collect();
        let sum: f64 = powered.iter().sum();
        for i in 0..7 {
            assert!((probs[i] - powered[i] / sum).abs() < 1e-12);
        }
        let mut rng = seed::rng(42, Stream::Replay, 0);
        let mut counts = [0usize; 7];
        let mut b = Batch::default();
        for _ in 0..1000 {
            assert!(p.sample(7, &mut rng, &mut b));
            b.indices.iter().for_each(|&i| counts[i] += 1);
        }
        // 6 degrees of freedom: the 99.9% quantile is 22.46.
        let chi = chi_square(&counts, &probs);
        assert!(chi < 22.46, "chi-square {chi}, counts {counts:?}");
    }

    #[test]
    fn weights_match_a_hand_worked_example() {
        // alpha = 1, beta = 0.5: priorities 1, 3 -> P = 0.25, 0.75, N = 2.
        // w = (N P)^-beta = 0.5^-0.5 = 1.41421, 1.5^-0.5 = 0.81650; max = 1.41421.
        // Normalised: 1.0 and 0.57735.
        let params = PerParams {
            alpha: 1.0,
            beta0: 0.5,
            ..PerParams::default()
        };
        let mut p = filled(2, &[1.0, 3.0], params);
        let mut rng = seed::rng(0, Stream::Replay, 0);
        let mut b = Batch::default();
        let mut seen = [None; 2];
        for _ in 0..50 {
            assert!(p.sample(2, &mut rng, &mut b));
            for (&i, &w) in b.indices.iter().zip(&b.weights) {
                seen[i] = Some(w);
            }
        }
        assert!((seen[0].expect("slot 0 drawn") - 1.0).abs() < 1e-6);
        assert!((seen[1].expect("slot 1 drawn") - 0.577_350_3).abs() < 1e-6);
        p.set_progress(1.0);
        assert_eq!(p.beta(), 1.0);
        p.set_progress(0.5);
        assert!((p.beta() - 0.75).abs() < 1e-12);
    }

    #[test]
    fn a_scored_transition_starts_at_its_score_and_never_above_the_largest() {
        let params = PerParams {
            alpha: 0.5,
            ..PerParams::default()
        };
        let mut p = Prioritized::new(8, test_layout(), params).expect("buffer");
        p.update_priorities(&[], &[]).expect("nothing to update");
        let scored = |priority| {
            let mut one = Records::with_capacity(test_layout(), 1);
            one.push_transition(&Transition {
                priority,
                ..transition(0.0)
            });
            one
        };
        p.push(&transition(0.0));
        p.push_scored(scored(0.25).get(0));
        p.push_scored(scored(9.0).get(0));
        p.push_scored(scored(0.0).get(0));
        let leaf = |p: &Prioritized, i| p.tree.get(i);
        let p = &mut p;
        assert_eq!(
            leaf(p, 0),
            1.0,
            "unscored: the largest priority, 1 at the start"
        );
        assert!((leaf(p, 1) - (0.25f64 + 1e-6).sqrt()).abs() < 1e-9);
        assert_eq!(leaf(p, 2), 1.0, "capped at the largest priority");
        assert!(
            (leaf(p, 3) - 1e-6f64.sqrt()).abs() < 1e-12,
            "eps keeps it drawable"
        );
        p.update_priorities(&[0], &[3.0]).expect("finite");
        p.push_scored(scored(9.0).get(0));
        assert!(
            (leaf(p, 4) - (3.0f64 + 1e-6).sqrt()).abs() < 1e-9,
            "the new largest"
        );
    }

    #[test]
    fn priority_updates_move_the_distribution_and_bad_ones_are_refused() {
        let mut p = filled(4, &[1.0; 4], PerParams::default());
        let before = p.probability(2);
        p.update_priorities(&[2], &[5.0]).expect("update");
        // p = 5^0.6 = 2.63 against three 1s: P = 2.63 / 5.63 = 0.467, up from 0.25.
        assert!((p.probability(2) - 2.626_527 / 5.626_527).abs() < 1e-5);
        assert!(p.probability(2) > 1.8 * before);
        assert!(matches!(
            p.update_priorities(&[1], &[f32::NAN]),
            Err(ReplayError::BadPriority { index: 1, .. })
        ));
        assert!(matches!(
            p.set_priority(0, -1.0),
            Err(ReplayError::BadPriority { .. })
        ));
        assert!(matches!(
            p.set_priority(9, 1.0),
            Err(ReplayError::BadIndex { .. })
        ));
        // New transitions enter at the largest priority seen.
        p.push(&transition(9.0));
        let slot = 0; // the ring wrapped onto slot 0
        assert!((p.tree.get(slot) - (5.0f64 + 1e-6).powf(0.6)).abs() < 1e-9);
    }

    #[test]
    fn zero_priority_is_never_sampled() {
        let mut p = filled(5, &[1.0, 0.0, 1.0, 0.0, 1.0], PerParams::default());
        let mut rng = seed::rng(3, Stream::Replay, 0);
        let mut b = Batch::default();
        for _ in 0..2000 {
            assert!(p.sample(5, &mut rng, &mut b));
            assert!(b.indices.iter().all(|&i| i % 2 == 0), "{:?}", b.indices);
        }
    }

    #[test]
    fn equal_priorities_behave_as_uniform_with_unit_weights() {
        let mut p = filled(10, &[2.0; 10], PerParams::default());
        let mut rng = seed::rng(5, Stream::Replay, 0);
        let mut b = Batch::default();
        let mut counts = [0usize; 10];
        for _ in 0..1000 {
            assert!(p.sample(10, &mut rng, &mut b));
            assert!(b.weights.iter().all(|&w| (w - 1.0).abs() < 1e-6));
            b.indices.iter().for_each(|&i| counts[i] += 1);
        }
        // 9 degrees of freedom: the 99.9% quantile is 27.88.
        assert!(chi_square(&counts, &[0.1; 10]) < 27.88, "{counts:?}");
    }

    #[test]
    fn capacity_one_and_non_power_of_two_capacity() {
        let mut one = filled(1, &[3.0], PerParams::default());
        let mut rng = seed::rng(0, Stream::Replay, 0);
        let mut b = Batch::default();
        assert!(one.sample(1, &mut rng, &mut b));
        assert_eq!((b.indices[0], b.weights[0]), (0, 1.0));
        one.push(&transition(7.0));
        assert!(one.sample(1, &mut rng, &mut b));
        assert_eq!(b.transitions.get(0).obs()[0], 7.0);

        let pri: Vec<f64> = (1..=37).map(f64::from).collect();
        let mut odd = filled(
            37,
            &pri,
            PerParams {
                alpha: 1.0,
                ..PerParams::default()
            },
        );
        let mut counts = vec![0usize; 37];
        for _ in 0..400 {
            assert!(odd.sample(37, &mut rng, &mut b));
            b.indices.iter().for_each(|&i| counts[i] += 1);
        }
        let probs: Vec<f64> = (0..37).map(|i| odd.probability(i)).collect();
        // 36 degrees of freedom: the 99.9% quantile is 67.99.
        assert!(chi_square(&counts, &probs) < 67.99);
    }

    #[test]
    fn bad_params_are_refused() {
        let bad = PerParams {
            alpha: 1.5,
            ..PerParams::default()
        };
        assert!(matches!(
            Prioritized::new(4, test_layout(), bad),
            Err(ReplayError::BadParams(_))
        ));
        let bad = PerParams {
            eps: 0.0,
            ..PerParams::default()
        };
        assert!(matches!(
            Prioritized::new(4, test_layout(), bad),
            Err(ReplayError::BadParams(_))
        ));
    }
}
