"""Gymnasium envs of any observation width, for the wide-transition tests: `WideD-v0`
for D in WIDTHS, made as `gym.make("wide_env:Wide8-v0")` with this directory on the
path.

The observation of step t is t/64 in every value but value k, which is k (so that a
stored record shows which value went where); action 1 earns 1, action 0 nothing; an
episode terminates after 32 steps. Cheap, so that the learner's side is what a test of
width exercises."""

import gymnasium as gym
import numpy as np

WIDTHS = (8, 9, 128, 4096)
EPISODE = 32


class Wide(gym.Env):
    def __init__(self, dim):
        self.dim = dim
        self.observation_space = gym.spaces.Box(-1e6, 1e6, (dim,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def _obs(self):
        obs = np.full(self.dim, self.t / 64.0, np.float32)
        obs[: min(self.dim, 8)] = np.arange(min(self.dim, 8), dtype=np.float32)
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), float(action), self.t >= EPISODE, False, {}


for _d in WIDTHS:
    gym.register(id=f"Wide{_d}-v0", entry_point=Wide, kwargs={"dim": _d})
