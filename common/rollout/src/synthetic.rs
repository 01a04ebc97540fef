//! Synthetic envs ([`dqn_env::synthetic`]) stepped epsilon-greedily by an actor, each
//! step written straight into a record of the env's width: what the throughput rows of
//! wide transitions measure, with no observation copied on the way but into the record.

use crate::schedule::Schedule;
use crate::score::Scorer;
use crate::seed::{self, Rng, Stream};
use crate::stepper::explore;
use crate::vec_stepper::env_stream;
use dqn_env::EnvError;
use dqn_env::synthetic::Synthetic;
use dqn_nn::qnet::{Activations, QNetwork, argmax};
use dqn_wire::Transition;
use dqn_wire::record::{self, RecordLayout};

/// One synthetic env and its streams.
#[derive(Debug, Clone)]
struct Lane {
    env: Synthetic,
    /// The observation the next action is chosen in.
    obs: Vec<f32>,
    reset_rng: Rng,
    explore_rng: Rng,
}

/// `K` synthetic envs of one width under one schedule, stepped in turn: transition `i`
/// of a batch is lane `i % K`'s, as the learner reads interleaved lanes.
#[derive(Debug, Clone)]
pub struct SyntheticStepper {
    lanes: Vec<Lane>,
    layout: RecordLayout,
    schedule: Schedule,
    /// Env steps of the slot before this actor (the schedule continues from there).
    base: u64,
    steps: u64,
    next: usize,
    /// The observation after a step, written before it goes into the record.
    next_obs: Vec<f32>,
    /// Scores each step's priority (a setting of the run, not state).
    scorer: Option<Scorer>,
}

impl SyntheticStepper {
    /// `envs` (at least 1) synthetic envs of `layout`'s width for the actor whose seed
    /// stream is `stream` under `seed`, each already reset.
    pub fn new(
        layout: RecordLayout,
        schedule: Schedule,
        seed: u64,
        stream: u64,
        envs: usize,
    ) -> Self {
        let lanes = (0..envs.max(1))
            .map(|j| {
                let stream = env_stream(stream, j);
                let mut lane = Lane {
                    env: Synthetic::new(layout.dim()),
                    obs: vec![0.0; layout.dim()],
                    reset_rng: seed::rng(seed, Stream::EnvReset, stream),
                    explore_rng: seed::rng(seed, Stream::Explore, stream),
                };
                lane.env.reset(&mut lane.reset_rng);
                lane.env.observe(&mut lane.obs);
                lane
            })
            .collect();
        Self {
            lanes,
            layout,
            schedule,
            base: 0,
            steps: 0,
            next: 0,
            next_obs: vec![0.0; layout.dim()],
            scorer: None,
        }
    }

    /// The same envs scoring every step's priority with `scorer`, as
    /// [`crate::Stepper::scored`] does.
    pub fn scored(mut self, scorer: Option<Scorer>) -> Self {
        self.scorer = scorer;
        self
    }

    /// True when every step is scored.
    pub fn scores(&self) -> bool {
        self.scorer.is_some()
    }

    /// The same envs with `steps` env steps of the slot already behind the schedule.
    pub fn continuing_at(mut self, steps: u64) -> Self {
        self.base = steps;
        self
    }

    /// Environments stepped together.
    pub fn len(&self) -> usize {
        self.lanes.len()
    }

    /// Always false: there is at least one env.
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// Env steps taken by the slot, all envs together (the schedule's t).
    pub fn steps(&self) -> u64 {
        self.base + self.steps
    }

    /// Epsilon at the next step.
    pub fn epsilon(&self) -> f64 {
        self.schedule.epsilon(self.steps())
    }

    /// Steps the next lane once, its action epsilon-greedy under `net`, and writes the
    /// transition into `out` (one record of the env's width).
    pub fn step_into(
        &mut self,
        out: &mut [f32],
        net: &QNetwork,
        acts: &mut Activations,
    ) -> Result<(), EnvError> {
        let epsilon = self.epsilon();
        let this = self.next;
        self.next = (self.next + 1) % self.lanes.len();
        let lane = &mut self.lanes[this];
        let (action, q_taken) = match self.scorer {
            None => (
                net.epsilon_greedy(&lane.obs, epsilon, &mut lane.explore_rng, acts),
                0.0,
            ),
            Some(_) => {
                let explored = explore(&mut lane.explore_rng, epsilon, net.shape().output() as u32);
                let q = net.q_values(&lane.obs, acts);
                let action = explored.unwrap_or_else(|| argmax(q));
                (action, q[action as usize])
            }
        };
        let step = lane.env.step(action)?;
        lane.env.observe(&mut self.next_obs);
        let mut t = Transition {
            action,
            reward: step.reward,
            terminated: u8::from(step.terminated),
            ..Transition::default()
        };
        if let Some(scorer) = self.scorer {
            let q_next: &[f32] = if step.terminated {
                &[]
            } else {
                net.q_values(&self.next_obs, acts)
            };
            scorer.assign(&mut t, q_taken, q_next);
        }
        record::write_fields(out, self.layout, &t, &lane.obs, &self.next_obs);
        self.steps += 1;
        if step.terminated {
            lane.env.reset(&mut lane.reset_rng);
            lane.env.observe(&mut lane.obs);
        } else {
            std::mem::swap(&mut lane.obs, &mut self.next_obs);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dqn_nn::NetShape;
    use dqn_wire::Records;

    #[test]
    fn lanes_interleave_and_each_continues_its_own_episode_at_any_width() {
        for dim in [1, 8, 4096] {
            let env = dqn_env::EnvId::synthetic(dim as u32).expect("fits");
            let shape = NetShape::for_env(env.spec(), &[8]).expect("shape");
            let net = QNetwork::init(shape, &mut seed::rng(1, Stream::NetInit, 0));
            let mut acts = Activations::new(net.shape(), 1);
            let layout = RecordLayout::new(dim).expect("fits");
            let schedule: Schedule = "linear:50".parse().expect("schedule");
            let mut s = SyntheticStepper::new(layout, schedule, 7, 1, 3).continuing_at(10);
            let mut r = Records::with_capacity(layout, 0);
            r.fill_with(600, |out| s.step_into(out, &net, &mut acts).expect("steps"));
            assert_eq!((s.steps(), s.len()), (610, 3));
            let env_spec = env.spec();
            for (i, rec) in r.iter().enumerate() {
                assert!(rec.is_valid(&env_spec), "D = {dim}, record {i}");
                // Each lane's steps continue where its last one ended, or start anew
                // after its episode ended.
                if let Some(prev) = i.checked_sub(3).map(|p| r.get(p))
                    && !prev.episode_end()
                {
                    assert_eq!(prev.next_obs(), rec.obs(), "D = {dim}, record {i}");
                }
            }
            let ends = r.iter().filter(|rec| rec.terminated() == 1).count();
            assert_eq!(ends, 600 / 100, "every lane's episodes are 100 steps");
            // The same seed gives the same records.
            let mut again = SyntheticStepper::new(layout, schedule, 7, 1, 3).continuing_at(10);
            let mut r2 = Records::with_capacity(layout, 0);
            r2.fill_with(600, |out| {
                again.step_into(out, &net, &mut acts).expect("steps")
            });
            assert_eq!(r, r2);
            // Scored, every step carries its TD error under the net.
            let mut scored = SyntheticStepper::new(layout, schedule, 7, 1, 3)
                .scored(Some(Scorer { gamma: 0.9 }));
            let mut r3 = Records::with_capacity(layout, 0);
            r3.fill_with(50, |out| {
                scored.step_into(out, &net, &mut acts).expect("steps")
            });
            assert!(scored.scores() && r3.iter().all(|rec| rec.is_valid(&env_spec)));
            assert!(r3.iter().any(|rec| rec.priority() > 0.0), "D = {dim}");
        }
    }
}
