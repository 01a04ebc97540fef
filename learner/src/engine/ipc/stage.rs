//! Batches admitted while the training thread holds the session, kept until the runner
//! has it back: their headers, and their records copied out of shared memory (so that
//! the actor's sample goes back at once).

use dqn_wire::{BatchHeader, RecordLayout, RecordSlice, Records};

/// The staged batches, in the order they were admitted.
#[derive(Debug, Default)]
pub(super) struct Stage {
    /// Each batch's header and its number of records.
    batches: Vec<(BatchHeader, usize)>,
    /// Every staged record, batch after batch, at the run's layout.
    records: Records,
}

impl Stage {
    /// An empty stage for records of `layout`.
    pub fn new(layout: RecordLayout) -> Self {
        Self {
            batches: Vec::new(),
            records: Records::with_capacity(layout, 0),
        }
    }

    /// Keeps an admitted batch (of the run's layout) until the session is the runner's
    /// again.
    pub fn push(&mut self, h: &BatchHeader, records: RecordSlice<'_>) {
        self.batches.push((*h, records.len()));
        self.records.extend_from_slice(records);
    }

    /// Transitions staged.
    pub fn transitions(&self) -> usize {
        self.records.len()
    }

    /// Each staged batch in turn.
    pub fn iter(&self) -> impl Iterator<Item = (&BatchHeader, RecordSlice<'_>)> {
        let all = self.records.as_slice();
        let mut start = 0;
        self.batches.iter().map(move |(h, n)| {
            let batch = all.range(start, *n);
            start += n;
            (h, batch)
        })
    }

    /// Empties the stage, keeping its room.
    pub fn clear(&mut self) {
        self.batches.clear();
        self.records.clear_as(self.records.layout());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_wire::Transition;

    fn layout() -> RecordLayout {
        RecordLayout::new(8).expect("fits")
    }

    fn batch(actor: u32, rewards: &[f32]) -> (BatchHeader, Records) {
        let h = BatchHeader {
            actor,
            count: rewards.len() as u32,
            ..BatchHeader::default()
        };
        let mut records = Records::with_capacity(layout(), rewards.len());
        for &reward in rewards {
            let t = Transition {
                reward,
                ..Transition::default()
            };
            records.push_fields(&t, &[reward; 8], &[-reward; 8]);
        }
        (h, records)
    }

    #[test]
    fn staged_batches_come_back_in_order_each_with_its_own_records() {
        let mut stage = Stage::new(layout());
        let (a, b) = (batch(0, &[1.0, 2.0, 3.0]), batch(1, &[4.0]));
        stage.push(&a.0, a.1.as_slice());
        stage.push(&b.0, b.1.as_slice());
        assert_eq!(stage.transitions(), 4);
        let back: Vec<(u32, Vec<f32>, Vec<f32>)> = stage
            .iter()
            .map(|(h, r)| {
                let rewards = r.iter().map(|r| r.reward()).collect();
                let obs = r.iter().map(|r| r.obs()[7]).collect();
                (h.actor, rewards, obs)
            })
            .collect();
        assert_eq!(
            back,
            vec![
                (0, vec![1.0, 2.0, 3.0], vec![1.0, 2.0, 3.0]),
                (1, vec![4.0], vec![4.0])
            ]
        );
        stage.clear();
        assert_eq!(stage.transitions(), 0);
        assert_eq!(stage.iter().count(), 0);
    }
}
