"""Checks which Gymnasium spaces a Python actor takes, before it claims a slot (no learner
runs): prints one line per env, `taken D A` or `refused: <message>`."""

import gymnasium as gym
import numpy as np

import dqn_shm


class Spaces(gym.Env):
    def __init__(self, observation_space, action_space):
        self.observation_space = observation_space
        self.action_space = action_space


box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
CASES = {
    "int-grid": Spaces(gym.spaces.Box(0, 255, (2, 3), np.uint8), gym.spaces.Discrete(4)),
    "f64-column": Spaces(gym.spaces.Box(-1.0, 1.0, (5, 1), np.float64), gym.spaces.Discrete(256)),
    "dict": Spaces(gym.spaces.Dict({"a": box}), gym.spaces.Discrete(2)),
    "tuple": Spaces(gym.spaces.Tuple((box, box)), gym.spaces.Discrete(2)),
    "bool-box": Spaces(gym.spaces.Box(0, 1, (3,), np.bool_), gym.spaces.Discrete(2)),
    "multi-discrete": Spaces(box, gym.spaces.MultiDiscrete([2, 3])),
    "continuous": Spaces(box, gym.spaces.Box(-1.0, 1.0, (1,), np.float32)),
    "one-action": Spaces(box, gym.spaces.Discrete(1)),
    "257-actions": Spaces(box, gym.spaces.Discrete(257)),
    "offset-actions": Spaces(box, gym.spaces.Discrete(3, start=1)),
    "widest": Spaces(gym.spaces.Box(-1.0, 1.0, (64, 64), np.float32), gym.spaces.Discrete(2)),
    "too-wide": Spaces(gym.spaces.Box(-1.0, 1.0, (4097,), np.float32), gym.spaces.Discrete(2)),
    "empty": Spaces(gym.spaces.Box(-1.0, 1.0, (0,), np.float32), gym.spaces.Discrete(2)),
}

for name, env in CASES.items():
    try:
        a = dqn_shm.Actor("nobody", 0, env)
        print(f"{name}: taken {a.obs_dim} {a.num_actions}")
    except dqn_shm.ActorError as e:
        print(f"{name}: refused: {e}")
