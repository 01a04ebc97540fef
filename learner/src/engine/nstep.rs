//! n-step returns: the single steps an env stream makes go in, the transitions replay
//! stores come out, each summing up to `n` rewards.
//!
//! The sums are made here, on the learner, per stream (the sync engine's env, or one env
//! lane of one actor incarnation), not on the actors: the learner follows each lane's
//! episodes from the single-step rewards it receives, every kind of actor (Rust, Python,
//! remote) gets n-step returns with no code of its own, and the wire carries what an env
//! did rather than a hyperparameter's product.

use dqn_wire::Transition;
use std::collections::VecDeque;

/// The pending steps of one stream, folded into n-step transitions as they complete.
///
/// A step enters with `steps == 1`. The transition that starts at step `i` leaves when
/// step `i + n - 1` arrives: its reward is `sum_k gamma^k r_{i+k}` over the `n` steps, its
/// `next_obs` the last step's, and it bootstraps with `gamma^n`. Where an episode ends
/// (terminated or truncated) every pending step leaves at once with the sum up to that
/// end and the end's flags, so a terminated one never bootstraps and a truncated one
/// bootstraps from its last observation with `gamma^k` for the `k` steps it spans. A
/// step that does not continue the last one (its `obs` is not the last `next_obs`: an
/// episode the actor abandoned, a lost batch) first cuts what is pending the same way,
/// bootstrapping from the last observation reached. With `n == 1` every step leaves as
/// it came.
#[derive(Debug, Clone, PartialEq)]
pub struct NStep {
    n: usize,
    gamma: f64,
    pending: VecDeque<Transition>,
}

impl NStep {
    /// A window of `n` steps (1..=[`dqn_wire::MAX_N_STEP`], validated with the config)
    /// discounting by `gamma`.
    pub fn new(n: u64, gamma: f32) -> Self {
        let n = n.clamp(1, u64::from(dqn_wire::MAX_N_STEP)) as usize;
        Self {
            n,
            gamma: f64::from(gamma),
            pending: VecDeque::with_capacity(n),
        }
    }

    /// The same window holding `pending` (a checkpoint's, oldest first); None when they
    /// do not fit it: too many, or not single steps.
    pub fn restored(mut self, pending: &[Transition]) -> Option<Self> {
        if pending.len() >= self.n || pending.iter().any(|t| t.steps != 1) {
            return None;
        }
        self.pending.extend(pending.iter().copied());
        Some(self)
    }

    /// The steps still waiting for later ones, oldest first (for checkpoints).
    pub fn pending(&self) -> Vec<Transition> {
        self.pending.iter().copied().collect()
    }

    /// Steps waiting for later ones.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// True when no step is waiting.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// Takes single step `t` and hands every transition it completes to `store`, oldest
    /// first.
    #[inline]
    pub fn push(&mut self, t: &Transition, mut store: impl FnMut(&Transition)) {
        if self.n == 1 {
            return store(t);
        }
        if self
            .pending
            .back()
            .is_some_and(|last| last.next_obs != t.obs)
        {
            self.cut(&mut store);
        }
        self.pending.push_back(*t);
        if t.episode_end() {
            self.cut(&mut store);
        } else if self.pending.len() == self.n {
            store(&self.oldest());
            self.pending.pop_front();
        }
    }

    /// Hands every pending step to `store` as a transition up to the last one.
    fn cut(&mut self, store: &mut impl FnMut(&Transition)) {
        while !self.pending.is_empty() {
            store(&self.oldest());
            self.pending.pop_front();
        }
    }

    /// The transition from the oldest pending step to the newest.
    fn oldest(&self) -> Transition {
        let (first, last) = match (self.pending.front(), self.pending.back()) {
            (Some(f), Some(l)) => (f, l),
            _ => unreachable!("called with steps pending"),
        };
        // The first reward as it came (a single step stays bit for bit what it was).
        let mut reward = f64::from(first.reward);
        let mut discount = 1.0;
        for s in self.pending.iter().skip(1) {
            discount *= self.gamma;
            reward += discount * f64::from(s.reward);
        }
        Transition {
            obs: first.obs,
            action: first.action,
            reward: reward as f32,
            next_obs: last.next_obs,
            terminated: last.terminated,
            truncated: last.truncated,
            steps: self.pending.len() as u16,
            priority: first.priority,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Step `i` of a chain: obs `[i]`, next `[i + 1]`, action `i % 2`, reward `r`.
    fn step(i: usize, r: f32) -> Transition {
        let mut t = Transition {
            action: (i % 2) as u32,
            reward: r,
            ..Transition::default()
        };
        t.obs[0] = i as f32;
        t.next_obs[0] = (i + 1) as f32;
        t
    }

    fn run(w: &mut NStep, steps: &[Transition]) -> Vec<Transition> {
        let mut out = Vec::new();
        for t in steps {
            w.push(t, |s| out.push(*s));
        }
        out
    }

    #[test]
    fn a_full_window_sums_n_discounted_rewards_and_bootstraps_from_the_nth() {
        let mut w = NStep::new(3, 0.5);
        let out = run(
            &mut w,
            &[step(0, 1.0), step(1, 2.0), step(2, 4.0), step(3, 8.0)],
        );
        assert_eq!(out.len(), 2);
        // 1 + 0.5 * 2 + 0.25 * 4 = 3; 2 + 0.5 * 4 + 0.25 * 8 = 6.
        assert_eq!((out[0].reward, out[1].reward), (3.0, 6.0));
        assert_eq!(
            (out[0].obs[0], out[0].next_obs[0], out[0].action),
            (0.0, 3.0, 0)
        );
        assert_eq!(
            (out[1].obs[0], out[1].next_obs[0], out[1].action),
            (1.0, 4.0, 1)
        );
        assert!(out.iter().all(|t| t.steps == 3 && t.terminated == 0));
        assert_eq!(w.len(), 2);
    }

    #[test]
    fn a_terminated_episode_cuts_every_sum_at_its_end_without_bootstrap() {
        let mut w = NStep::new(3, 0.5);
        let mut end = step(2, 4.0);
        end.terminated = 1;
        let out = run(&mut w, &[step(0, 1.0), step(1, 2.0), end, step(10, 1.0)]);
        // The window of three completes with the end, then each shorter tail leaves.
        let got: Vec<_> = out.iter().map(|t| (t.obs[0], t.reward, t.steps)).collect();
        assert_eq!(got, vec![(0.0, 3.0, 3), (1.0, 4.0, 2), (2.0, 4.0, 1)]);
        assert!(
            out.iter()
                .all(|t| t.terminated == 1 && t.next_obs[0] == 3.0)
        );
        // The next episode starts an empty window.
        assert_eq!(w.pending(), vec![step(10, 1.0)]);
    }

    #[test]
    fn a_truncated_episode_bootstraps_each_tail_from_its_last_observation() {
        let mut w = NStep::new(4, 0.5);
        let mut end = step(1, 2.0);
        end.truncated = 1;
        let out = run(&mut w, &[step(0, 1.0), end]);
        let got: Vec<_> = out
            .iter()
            .map(|t| (t.reward, t.steps, t.next_obs[0]))
            .collect();
        assert_eq!(got, vec![(2.0, 2, 2.0), (2.0, 1, 2.0)]);
        assert!(out.iter().all(|t| t.truncated == 1 && t.terminated == 0));
        assert!(w.is_empty());
    }

    #[test]
    fn a_step_that_does_not_continue_the_last_cuts_the_window_first() {
        let mut w = NStep::new(3, 0.5);
        // Step 5 does not start where step 1 ended (a lost batch, an abandoned episode).
        let out = run(&mut w, &[step(0, 1.0), step(1, 2.0), step(5, 7.0)]);
        let got: Vec<_> = out.iter().map(|t| (t.obs[0], t.reward, t.steps)).collect();
        assert_eq!(got, vec![(0.0, 2.0, 2), (1.0, 2.0, 1)]);
        assert!(out.iter().all(|t| t.next_obs[0] == 2.0 && !t.episode_end()));
        assert_eq!(w.pending(), vec![step(5, 7.0)]);
    }

    #[test]
    fn one_step_passes_every_step_through_unchanged() {
        let mut w = NStep::new(1, 0.99);
        let mut steps: Vec<_> = (0..6).map(|i| step(i, -0.0 - i as f32)).collect();
        steps[3].terminated = 1;
        steps[4] = step(9, 0.25);
        steps[5].truncated = 1;
        let out = run(&mut w, &steps);
        assert_eq!(out.len(), steps.len());
        for (a, b) in out.iter().zip(&steps) {
            assert_eq!(a, b);
            assert_eq!(a.reward.to_bits(), b.reward.to_bits());
        }
        assert!(w.is_empty());
    }

    #[test]
    fn a_restored_window_continues_as_the_original() {
        let steps: Vec<_> = (0..7).map(|i| step(i, i as f32)).collect();
        let mut a = NStep::new(3, 0.9);
        run(&mut a, &steps[..4]);
        let mut b = NStep::new(3, 0.9).restored(&a.pending()).expect("fits");
        assert_eq!(run(&mut a, &steps[4..]), run(&mut b, &steps[4..]));
        assert!(NStep::new(2, 0.9).restored(&steps[..2]).is_none());
        let mut long = step(0, 1.0);
        long.steps = 2;
        assert!(NStep::new(3, 0.9).restored(&[long]).is_none());
    }
}
