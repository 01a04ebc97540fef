//! The study's "no experience replay": every update trains on the newest transitions.

use super::{Batch, ReplayError, Ring};
use dqn_wire::{RecordLayout, Transition};

/// Keeps the newest `capacity` transitions; a batch is the newest `size` of them.
#[derive(Debug, Clone)]
pub struct Recent {
    pub(super) ring: Ring,
}

impl Recent {
    /// A buffer of `capacity` (only the newest `batch` are ever read).
    pub fn new(capacity: usize, layout: RecordLayout) -> Result<Self, ReplayError> {
        Ok(Self {
            ring: Ring::new(capacity, layout)?,
        })
    }

    /// Stores one transition.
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

    /// The newest `size` transitions, oldest first.
    pub fn sample(&mut self, size: usize, out: &mut Batch) -> bool {
        out.clear(self.ring.layout());
        let len = self.ring.len();
        if size == 0 || size > len {
            return false;
        }
        let cap = self.ring.capacity;
        out.indices
            .extend((0..size).map(|k| (self.ring.next + cap - size + k) % cap));
        out.weights.resize(size, 1.0);
        out.transitions.gather(self.ring.slots(), &out.indices);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{test_layout, transition};

    #[test]
    fn returns_the_newest_in_order_across_wrap_around() {
        let mut r = Recent::new(5, test_layout()).expect("buffer");
        let mut b = Batch::default();
        for i in 0..3 {
            r.push(&transition(i as f32));
        }
        assert!(!r.sample(4, &mut b));
        for i in 3..12 {
            r.push(&transition(i as f32));
        }
        assert!(r.sample(3, &mut b));
        let tags: Vec<f32> = b.transitions.iter().map(|t| t.obs()[0]).collect();
        assert_eq!(tags, vec![9.0, 10.0, 11.0]);
        assert_eq!(r.len(), 5);
    }
}
