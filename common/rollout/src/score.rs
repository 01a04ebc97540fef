//! Initial priorities computed where transitions are made (Ape-X): the actor that took a
//! step knows its network's Q-values for it, so it can price the step's TD error at the
//! cost of one more forward pass (over the next observations), and the learner need not
//! start every new transition at the largest priority it has seen.

use dqn_nn::qnet::argmax;
use dqn_wire::Transition;

/// Scores each step with `|Q(s, a) - (r + gamma * max_a' Q(s', a'))|` under the acting
/// network (no bootstrap where the episode terminated, one where it was truncated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scorer {
    /// The run's discount.
    pub gamma: f32,
}

impl Scorer {
    /// Writes the priority of `t` into it, from the acting network's Q-value of the action
    /// taken and its Q-values of the next observation (unread when `t` terminated). A
    /// non-finite error (a diverged network) becomes `f32::MAX`, which the learner caps at
    /// its own largest priority, as if the actor had not scored the step.
    pub fn assign(&self, t: &mut Transition, q_taken: f32, q_next: &[f32]) {
        let bootstrap = if t.terminated != 0 {
            0.0
        } else {
            self.gamma * q_next[argmax(q_next) as usize]
        };
        let error = (q_taken - (t.reward + bootstrap)).abs();
        t.priority = if error.is_finite() { error } else { f32::MAX };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_score_is_the_one_step_td_error_and_a_terminal_does_not_bootstrap() {
        let s = Scorer { gamma: 0.5 };
        let mut t = Transition {
            reward: 1.0,
            ..Transition::default()
        };
        s.assign(&mut t, 3.0, &[2.0, 4.0]);
        assert_eq!(t.priority, 0.0, "3 - (1 + 0.5 * 4)");
        s.assign(&mut t, 0.0, &[2.0, 4.0]);
        assert_eq!(t.priority, 3.0);
        t.truncated = 1;
        s.assign(&mut t, 0.0, &[2.0, 4.0]);
        assert_eq!(t.priority, 3.0, "a truncated step still bootstraps");
        t.terminated = 1;
        s.assign(&mut t, 3.0, &[f32::NAN, f32::NAN]);
        assert_eq!(t.priority, 2.0, "a terminated step reads no next value");
        t.terminated = 0;
        s.assign(&mut t, f32::INFINITY, &[0.0, 0.0]);
        assert_eq!(t.priority, f32::MAX);
    }
}
