//! Uniform experience replay.

use super::{Batch, ReplayError, Ring};
use dqn_rollout::seed::Rng;
use dqn_wire::{RecordLayout, Transition};
use rand::RngExt;

/// A ring buffer sampled uniformly with replacement.
#[derive(Debug, Clone)]
pub struct Uniform {
    pub(super) ring: Ring,
}

impl Uniform {
    /// A buffer of `capacity` transitions.
    pub fn new(capacity: usize, layout: RecordLayout) -> Result<Self, ReplayError> {
        Ok(Self {
            ring: Ring::new(capacity, layout)?,
        })
    }

    /// Stores one transition, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transition) {
        self.ring.push(t);
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.ring.len() == 0
    }

    /// `size` transitions drawn uniformly with replacement.
    pub fn sample(&mut self, size: usize, rng: &mut Rng, out: &mut Batch) -> bool {
        out.clear(self.ring.layout());
        let len = self.ring.len();
        if size == 0 || size > len {
            return false;
        }
        out.indices
            .extend((0..size).map(|_| rng.random_range(0..len)));
        // All the misses in flight before the first copy waits for one.
        for &slot in &out.indices {
            self.ring.prefetch(slot);
        }
        out.transitions.gather(self.ring.slots(), &out.indices);
        out.weights.resize(size, 1.0);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{test_layout, transition};
    use dqn_rollout::seed::{self, Stream};

    #[test]
    fn wraps_around_and_samples_only_stored_slots() {
        let mut u = Uniform::new(4, test_layout()).expect("buffer");
        let mut rng = seed::rng(0, Stream::Replay, 0);
        let mut b = Batch::with_capacity(test_layout(), 64);
        for i in 0..10 {
            u.push(&transition(i as f32));
        }
        assert_eq!(u.len(), 4);
        assert!(!u.sample(5, &mut rng, &mut b), "more than stored");
        let mut seen = [false; 4];
        for _ in 0..16 {
            assert!(u.sample(4, &mut rng, &mut b));
            assert!(
                b.transitions
                    .iter()
                    .all(|t| (6.0..10.0).contains(&t.obs()[0]))
            );
            b.indices.iter().for_each(|&i| seen[i] = true);
        }
        assert_eq!(seen, [true; 4]);
    }

    #[test]
    fn capacity_one_holds_the_newest() {
        let mut u = Uniform::new(1, test_layout()).expect("buffer");
        let mut rng = seed::rng(0, Stream::Replay, 0);
        let mut b = Batch::default();
        assert!(!u.sample(1, &mut rng, &mut b));
        u.push(&transition(1.0));
        u.push(&transition(2.0));
        assert!(u.sample(1, &mut rng, &mut b));
        assert_eq!(b.transitions.get(0).obs()[0], 2.0);
        assert_eq!(
            Uniform::new(0, test_layout()).err(),
            Some(ReplayError::ZeroCapacity)
        );
    }
}
