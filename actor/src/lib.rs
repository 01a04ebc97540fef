//! The actor process: steps CartPole-v1 with its own schedule and streams transitions to the learner.
