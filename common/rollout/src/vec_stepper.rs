//! Several environments stepped together by one actor: each keeps its own seed streams
//! and episodes, and the greedy actions of all of them come from one batched forward
//! pass, which costs far less per observation than one pass each.

use crate::schedule::Schedule;
use crate::score::Scorer;
use crate::stepper::{MAX_CONSECUTIVE_REJECTS, Step, Stepper};
use dqn_env::{EnvError, EnvId};
use dqn_nn::qnet::{Activations, QNetwork, argmax};

/// Most environments one actor steps.
pub const MAX_ENVS_PER_ACTOR: usize = 256;

/// The seed stream of env `env` of the actor whose stream is `stream`: env 0 keeps the
/// actor's own (so one env acts as a single stepper does), the others are distinct from
/// every actor's and from each other.
pub fn env_stream(stream: u64, env: usize) -> u64 {
    stream + ((env as u64) << 40)
}

/// `K` environments stepped in lockstep under one epsilon schedule, read one transition
/// at a time.
#[derive(Debug, Clone)]
pub struct VecStepper {
    envs: Vec<Stepper>,
    schedule: Schedule,
    /// Env steps of the slot before this actor (the schedule continues from there); a
    /// single env carries them itself.
    base: u64,
    /// The greedy half of the batched choice: observation rows and their env.
    acts: Activations,
    rows: Vec<usize>,
    actions: Vec<Option<u32>>,
    /// Steps of the last lockstep round not read yet, in env order.
    ready: Vec<Step>,
    next: usize,
    /// Consecutive refused transitions per env.
    refused: Vec<u32>,
    /// Scores each step's priority (a setting of the run, not state).
    scorer: Option<Scorer>,
    /// With a scorer: each env's Q-value of the action it took this round.
    q_taken: Vec<f32>,
    /// The env of each step in `ready`.
    ready_env: Vec<usize>,
}

impl VecStepper {
    /// `envs` (1..=[`MAX_ENVS_PER_ACTOR`]) environments of kind `env` for the actor whose
    /// seed stream is `stream` under `seed`, each already reset, with room for a forward
    /// pass of `net` over all of them.
    ///
    /// # Panics
    /// If `envs` is out of range (validated where it is configured).
    pub fn new(
        env: EnvId,
        schedule: Schedule,
        seed: u64,
        stream: u64,
        envs: usize,
        net: &QNetwork,
    ) -> Result<Self, EnvError> {
        assert!(
            (1..=MAX_ENVS_PER_ACTOR).contains(&envs),
            "envs per actor out of range"
        );
        let steppers = (0..envs)
            .map(|j| Stepper::new(env, schedule, seed, env_stream(stream, j)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            envs: steppers,
            schedule,
            base: 0,
            acts: Activations::new(net.shape(), envs),
            rows: Vec::with_capacity(envs),
            actions: vec![None; envs],
            ready: Vec::with_capacity(envs),
            next: 0,
            refused: vec![0; envs],
            scorer: None,
            q_taken: vec![0.0; envs],
            ready_env: Vec::with_capacity(envs),
        })
    }

    /// The same envs scoring every step's priority with `scorer` (None: no scores, and
    /// no forward pass for the exploring envs).
    pub fn scored(mut self, scorer: Option<Scorer>) -> Self {
        self.envs = std::mem::take(&mut self.envs)
            .into_iter()
            .map(|e| e.scored(scorer))
            .collect();
        self.scorer = scorer;
        self
    }

    /// The same envs with `steps` env steps of the slot already behind the schedule.
    pub fn continuing_at(mut self, steps: u64) -> Self {
        if let [only] = self.envs.as_mut_slice() {
            *only = only.clone().continuing_at(steps);
        } else {
            self.base = steps;
        }
        self
    }

    /// True when every step is scored.
    pub fn scores(&self) -> bool {
        self.scorer.is_some()
    }

    /// Environments stepped together.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: there is at least one env.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Env steps taken by the slot, all envs together (the schedule's t).
    pub fn steps(&self) -> u64 {
        self.base + self.envs.iter().map(Stepper::steps).sum::<u64>()
    }

    /// Transitions refused for non-finite values so far, all envs together.
    pub fn rejected(&self) -> u64 {
        self.envs.iter().map(Stepper::rejected).sum()
    }

    /// Epsilon at the next round.
    pub fn epsilon(&self) -> f64 {
        self.schedule.epsilon(self.steps())
    }

    /// The next storable transition. With one env this is [`Stepper::step`] exactly; with
    /// more, every env takes one step per round (the round's epsilon at the slot's step
    /// count when it starts), and the round's transitions are handed out in env order.
    /// `acts` serves the single-env case.
    pub fn step(&mut self, net: &QNetwork, acts: &mut Activations) -> Result<Step, EnvError> {
        if let [only] = self.envs.as_mut_slice() {
            return only.step(net, acts);
        }
        while self.next == self.ready.len() {
            self.round(net)?;
        }
        self.next += 1;
        Ok(self.ready[self.next - 1])
    }

    /// One step of every env: exploring envs draw their action, the others get theirs
    /// from one forward pass over their observations (with a scorer, every env is in
    /// that pass, and one more over the next observations scores the steps).
    fn round(&mut self, net: &QNetwork) -> Result<(), EnvError> {
        let epsilon = self.epsilon();
        let n_actions = net.shape().output() as u32;
        let scoring = self.scorer.is_some();
        self.rows.clear();
        let input = self.acts.input_mut();
        for (j, env) in self.envs.iter_mut().enumerate() {
            self.actions[j] = env.explore(epsilon, n_actions);
            if self.actions[j].is_none() || scoring {
                let obs = env.observation();
                input
                    .column_mut(self.rows.len())
                    .rows_mut(0, obs.len())
                    .copy_from_slice(obs);
                self.rows.push(j);
            }
        }
        if !self.rows.is_empty() {
            net.forward_batch(&mut self.acts, self.rows.len());
            let out = self.acts.output();
            for (r, &j) in self.rows.iter().enumerate() {
                let q = out.column(r);
                let action = *self.actions[j].get_or_insert_with(|| argmax(q.as_slice()));
                self.q_taken[j] = q[action as usize];
            }
        }
        self.ready.clear();
        self.ready_env.clear();
        self.next = 0;
        for (j, env) in self.envs.iter_mut().enumerate() {
            let action = self.actions[j].unwrap_or_default();
            match env.apply(action, epsilon)? {
                Some(step) => {
                    self.refused[j] = 0;
                    self.ready.push(step);
                    self.ready_env.push(j);
                }
                None => {
                    self.refused[j] += 1;
                    if self.refused[j] >= MAX_CONSECUTIVE_REJECTS {
                        return Err(EnvError::NonFinite(MAX_CONSECUTIVE_REJECTS));
                    }
                }
            }
        }
        if let Some(scorer) = self.scorer {
            self.score(net, scorer);
        }
        Ok(())
    }

    /// Scores the round's steps from one forward pass over the next observations of
    /// those that did not terminate.
    fn score(&mut self, net: &QNetwork, scorer: Scorer) {
        let dim = net.shape().input();
        self.rows.clear();
        let input = self.acts.input_mut();
        for (k, step) in self.ready.iter().enumerate() {
            if step.transition.terminated == 0 {
                input
                    .column_mut(self.rows.len())
                    .rows_mut(0, dim)
                    .copy_from_slice(&step.transition.next_obs[..dim]);
                self.rows.push(k);
            }
        }
        if !self.rows.is_empty() {
            net.forward_batch(&mut self.acts, self.rows.len());
        }
        let out = self.acts.output();
        let mut row = 0;
        for (k, step) in self.ready.iter_mut().enumerate() {
            let q_next = if self.rows.get(row) == Some(&k) {
                row += 1;
                out.column(row - 1)
            } else {
                out.column(0)
            };
            let q_taken = self.q_taken[self.ready_env[k]];
            scorer.assign(&mut step.transition, q_taken, q_next.as_slice());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::{self, Stream};
    use crate::stepper::actor_stream;
    use dqn_nn::NetShape;

    fn net() -> QNetwork {
        let shape = NetShape::for_env(EnvId::CartPole.spec(), &[16, 16]).expect("shape");
        QNetwork::init(shape, &mut seed::rng(1, Stream::NetInit, 0))
    }

    fn schedule(s: &str) -> Schedule {
        s.parse().expect("schedule")
    }

    /// `rounds` rounds of `envs` envs, split back into each env's transitions.
    fn per_env(
        net: &QNetwork,
        s: Schedule,
        envs: usize,
        rounds: usize,
    ) -> Vec<Vec<dqn_wire::Transition>> {
        scored_per_env(net, s, envs, rounds, None)
    }

    /// [`per_env`] with each step scored by `scorer`.
    fn scored_per_env(
        net: &QNetwork,
        s: Schedule,
        envs: usize,
        rounds: usize,
        scorer: Option<Scorer>,
    ) -> Vec<Vec<dqn_wire::Transition>> {
        let stream = actor_stream(2, 0);
        let mut v = VecStepper::new(EnvId::CartPole, s, 7, stream, envs, net)
            .expect("envs")
            .scored(scorer);
        let mut acts = Activations::new(net.shape(), 1);
        let mut out = vec![Vec::new(); envs];
        for _ in 0..rounds {
            for e in out.iter_mut() {
                e.push(v.step(net, &mut acts).expect("steps").transition);
            }
        }
        assert_eq!(v.steps(), (envs * rounds) as u64);
        out
    }

    /// The same env stepped alone on its stream, at constant epsilon.
    fn alone(net: &QNetwork, s: Schedule, env: usize, steps: usize) -> Vec<dqn_wire::Transition> {
        let stream = env_stream(actor_stream(2, 0), env);
        let mut one = Stepper::new(EnvId::CartPole, s, 7, stream).expect("env");
        let mut acts = Activations::new(net.shape(), 1);
        (0..steps)
            .map(|_| one.step(net, &mut acts).expect("steps").transition)
            .collect()
    }

    #[test]
    fn one_env_acts_exactly_as_a_single_stepper() {
        let net = net();
        let s = schedule("linear:300,end=0.05");
        assert_eq!(per_env(&net, s, 1, 500)[0], alone(&net, s, 0, 500));
    }

    #[test]
    fn a_scored_step_is_the_same_step_priced_by_its_td_error() {
        let net = net();
        let scorer = Scorer { gamma: 0.9 };
        let mut one = Activations::new(net.shape(), 1);
        for envs in [1, 4] {
            let s = schedule("const:0.3");
            let plain = per_env(&net, s, envs, 200);
            let scored = scored_per_env(&net, s, envs, 200, Some(scorer));
            let mut terminals = 0;
            for (p, q) in plain.iter().flatten().zip(scored.iter().flatten()) {
                assert_eq!(p.priority, 0.0);
                assert_eq!(
                    dqn_wire::Transition {
                        priority: 0.0,
                        ..*q
                    },
                    *p,
                    "scoring changed a step ({envs} envs)"
                );
                let q_taken = net.q_values(&p.obs[..4], &mut one)[p.action as usize];
                let bootstrap = if p.terminated == 0 {
                    let next = net.q_values(&p.next_obs[..4], &mut one);
                    0.9 * next[argmax(next) as usize]
                } else {
                    terminals += 1;
                    0.0
                };
                let want = (q_taken - (p.reward + bootstrap)).abs();
                assert!(
                    (q.priority - want).abs() <= 1e-5 * (1.0 + want),
                    "{envs} envs: priority {} against {want}",
                    q.priority
                );
            }
            assert!(terminals > 0, "no episode ended in {envs} envs");
        }
    }

    #[test]
    fn each_env_keeps_its_own_streams_whether_it_explores_or_exploits() {
        let net = net();
        for s in ["const:1", "const:0", "const:0.3"].map(schedule) {
            let together = per_env(&net, s, 5, 300);
            for (j, env) in together.iter().enumerate() {
                assert_eq!(env, &alone(&net, s, j, 300), "env {j} under {s}");
            }
            assert_ne!(together[0], together[1], "envs share a stream");
        }
    }

    #[test]
    fn the_schedule_runs_on_the_slots_env_steps_and_continues_there() {
        let net = net();
        let s = schedule("linear:1000,end=0");
        let mut v = VecStepper::new(EnvId::CartPole, s, 0, 1, 4, &net)
            .expect("envs")
            .continuing_at(500);
        assert_eq!(v.steps(), 500);
        assert!((v.epsilon() - 0.5).abs() < 1e-12);
        let mut acts = Activations::new(net.shape(), 1);
        for _ in 0..8 {
            v.step(&net, &mut acts).expect("steps");
        }
        assert_eq!(v.steps(), 508);
        assert_eq!(v.len(), 4);
    }
}
