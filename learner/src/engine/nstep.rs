//! n-step returns: the single steps an env stream makes go in, the transitions replay
//! stores come out, each summing up to `n` rewards.
//!
//! The sums are made here, on the learner, per stream (the sync engine's env, or one env
//! lane of one actor incarnation), not on the actors: the learner follows each lane's
//! episodes from the single-step rewards it receives, every kind of actor (Rust, Python,
//! remote) gets n-step returns with no code of its own, and the wire carries what an env
//! did rather than a hyperparameter's product.

use dqn_wire::{Record, RecordLayout, Records, Transition};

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
///
/// Steps are records of the run's width, kept in a ring of `n` of them: a step is
/// copied once on its way in, and a completed transition once on its way out.
#[derive(Debug, Clone, PartialEq)]
pub struct NStep {
    n: usize,
    gamma: f64,
    /// The pending steps: `len` of them from slot `head` on, oldest first.
    ring: Records,
    head: usize,
    len: usize,
    /// The completed transition handed out.
    out: Records,
}

impl NStep {
    /// A window of `n` steps (1..=[`dqn_wire::MAX_N_STEP`], validated with the config)
    /// of records of `layout`, discounting by `gamma`.
    pub fn new(n: u64, gamma: f32, layout: RecordLayout) -> Self {
        let n = n.clamp(1, u64::from(dqn_wire::MAX_N_STEP)) as usize;
        let mut ring = Records::with_capacity(layout, 0);
        let mut out = Records::with_capacity(layout, 0);
        if n > 1 {
            ring.fill_with(n, |_| {});
            out.fill_with(1, |_| {});
        }
        Self {
            n,
            gamma: f64::from(gamma),
            ring,
            head: 0,
            len: 0,
            out,
        }
    }

    /// The same window holding `pending` (a checkpoint's, oldest first); None when they
    /// do not fit it: too many, or not single steps.
    pub fn restored(mut self, pending: &[Transition]) -> Option<Self> {
        if pending.len() >= self.n || pending.iter().any(|t| t.steps != 1) {
            return None;
        }
        for (i, t) in pending.iter().enumerate() {
            self.ring.set_transition(i, t);
        }
        self.len = pending.len();
        Some(self)
    }

    /// The steps still waiting for later ones, oldest first (for the sync engine's
    /// checkpoints: it steps built-in envs, whose steps fit a [`Transition`]).
    pub fn pending(&self) -> Vec<Transition> {
        (0..self.len)
            .filter_map(|k| self.step(k).to_transition())
            .collect()
    }

    /// Steps waiting for later ones.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no step is waiting.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Pending step `k` (0 the oldest).
    fn step(&self, k: usize) -> Record<'_> {
        pending_step(&self.ring, self.head, self.n, k)
    }

    /// Takes single step `r` and hands every transition it completes to `store`, oldest
    /// first.
    #[inline]
    pub fn push(&mut self, r: Record<'_>, mut store: impl FnMut(Record<'_>)) {
        if self.n == 1 {
            return store(r);
        }
        if self.len > 0 && self.step(self.len - 1).next_obs() != r.obs() {
            self.cut(&mut store);
        }
        let slot = (self.head + self.len) % self.n;
        self.ring.set(slot, r);
        self.len += 1;
        if r.episode_end() {
            self.cut(&mut store);
        } else if self.len == self.n {
            self.emit_oldest(&mut store);
        }
    }

    /// Hands every pending step to `store` as a transition up to the last one.
    fn cut(&mut self, store: &mut impl FnMut(Record<'_>)) {
        while self.len > 0 {
            self.emit_oldest(store);
        }
    }

    /// Hands `store` the transition from the oldest pending step to the newest, and
    /// drops the oldest.
    fn emit_oldest(&mut self, store: &mut impl FnMut(Record<'_>)) {
        let step = |k| pending_step(&self.ring, self.head, self.n, k);
        let (first, last) = (step(0), step(self.len - 1));
        // The first reward as it came (a single step stays bit for bit what it was).
        let mut reward = f64::from(first.reward());
        let mut discount = 1.0;
        for k in 1..self.len {
            discount *= self.gamma;
            reward += discount * f64::from(step(k).reward());
        }
        let head = Transition {
            action: first.action(),
            reward: reward as f32,
            terminated: last.terminated(),
            truncated: last.truncated(),
            steps: self.len as u16,
            priority: first.priority(),
            ..Transition::default()
        };
        self.out.set_fields(0, &head, first.obs(), last.next_obs());
        store(self.out.get(0));
        self.head = (self.head + 1) % self.n;
        self.len -= 1;
    }
}

/// Pending step `k` (0 the oldest) of a ring of `n` records whose oldest is at `head`.
fn pending_step(ring: &Records, head: usize, n: usize, k: usize) -> Record<'_> {
    ring.get((head + k) % n)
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

    fn layout() -> RecordLayout {
        RecordLayout::new(4).expect("fits")
    }

    fn window(n: u64, gamma: f32) -> NStep {
        NStep::new(n, gamma, layout())
    }

    fn run(w: &mut NStep, steps: &[Transition]) -> Vec<Transition> {
        let mut one = Records::with_capacity(layout(), 1);
        let mut out = Vec::new();
        for t in steps {
            one.clear_as(layout());
            one.push_transition(t);
            w.push(one.get(0), |s| out.push(s.to_transition().expect("fits")));
        }
        out
    }

    #[test]
    fn a_full_window_sums_n_discounted_rewards_and_bootstraps_from_the_nth() {
        let mut w = window(3, 0.5);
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
        let mut w = window(3, 0.5);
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
        let mut w = window(4, 0.5);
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
        let mut w = window(3, 0.5);
        // Step 5 does not start where step 1 ended (a lost batch, an abandoned episode).
        let out = run(&mut w, &[step(0, 1.0), step(1, 2.0), step(5, 7.0)]);
        let got: Vec<_> = out.iter().map(|t| (t.obs[0], t.reward, t.steps)).collect();
        assert_eq!(got, vec![(0.0, 2.0, 2), (1.0, 2.0, 1)]);
        assert!(out.iter().all(|t| t.next_obs[0] == 2.0 && !t.episode_end()));
        assert_eq!(w.pending(), vec![step(5, 7.0)]);
    }

    #[test]
    fn one_step_passes_every_step_through_unchanged() {
        let mut w = window(1, 0.99);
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
        let mut a = window(3, 0.9);
        run(&mut a, &steps[..4]);
        let mut b = window(3, 0.9).restored(&a.pending()).expect("fits");
        assert_eq!(run(&mut a, &steps[4..]), run(&mut b, &steps[4..]));
        assert!(window(2, 0.9).restored(&steps[..2]).is_none());
        let mut long = step(0, 1.0);
        long.steps = 2;
        assert!(window(3, 0.9).restored(&[long]).is_none());
    }
}
