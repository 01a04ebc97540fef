//! Batches admitted while the training thread holds the session, kept until the runner
//! has it back: their headers, and their transitions copied out of shared memory (so
//! that the actor's sample goes back at once).

use dqn_wire::{BatchHeader, Transition};

/// The staged batches, in the order they were admitted.
#[derive(Debug, Default)]
pub(super) struct Stage {
    /// Each batch's header and its number of transitions.
    batches: Vec<(BatchHeader, usize)>,
    /// Every staged transition, batch after batch.
    transitions: Vec<Transition>,
}

impl Stage {
    /// Keeps an admitted batch until the session is the runner's again.
    pub fn push(&mut self, h: &BatchHeader, transitions: &[Transition]) {
        self.batches.push((*h, transitions.len()));
        self.transitions.extend_from_slice(transitions);
    }

    /// Transitions staged.
    pub fn transitions(&self) -> usize {
        self.transitions.len()
    }

    /// Each staged batch in turn.
    pub fn iter(&self) -> impl Iterator<Item = (&BatchHeader, &[Transition])> {
        let mut rest = &self.transitions[..];
        self.batches.iter().map(move |(h, n)| {
            let (batch, after) = rest.split_at(*n);
            rest = after;
            (h, batch)
        })
    }

    /// Empties the stage, keeping its room.
    pub fn clear(&mut self) {
        self.batches.clear();
        self.transitions.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(actor: u32, rewards: &[f32]) -> (BatchHeader, Vec<Transition>) {
        let h = BatchHeader {
            actor,
            count: rewards.len() as u32,
            ..BatchHeader::default()
        };
        let t = rewards
            .iter()
            .map(|&reward| Transition {
                reward,
                ..Transition::default()
            })
            .collect();
        (h, t)
    }

    #[test]
    fn staged_batches_come_back_in_order_each_with_its_own_transitions() {
        let mut stage = Stage::default();
        let (a, b) = (batch(0, &[1.0, 2.0, 3.0]), batch(1, &[4.0]));
        stage.push(&a.0, &a.1);
        stage.push(&b.0, &b.1);
        assert_eq!(stage.transitions(), 4);
        let back: Vec<(u32, Vec<f32>)> = stage
            .iter()
            .map(|(h, t)| (h.actor, t.iter().map(|t| t.reward).collect()))
            .collect();
        assert_eq!(back, vec![(0, vec![1.0, 2.0, 3.0]), (1, vec![4.0])]);
        stage.clear();
        assert_eq!(stage.transitions(), 0);
        assert_eq!(stage.iter().count(), 0);
    }
}
