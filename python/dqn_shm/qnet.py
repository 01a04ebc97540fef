"""The Q-network's forward pass in numpy, over the learner's flat weights.

The flat layout is PyTorch's `nn.Sequential` of `nn.Linear` layers (common/nn/src/qnet.rs):
for each layer, the weight matrix `[out, in]` row-major, then the bias `[out]`; ReLU
between layers, none after the last. A dueling network's last layer gives the value V,
then the advantages A, and its Q-values are V + A - mean(A).
"""

import numpy as np


def layer_sizes(obs_dim, hidden, num_actions, dueling=False):
    """Widths from input to the last layer's outputs (one more with a dueling head)."""
    return [obs_dim, *hidden, num_actions + 1 if dueling else num_actions]


def num_params(sizes):
    """Parameters of a network of these widths."""
    return sum(o * i + o for i, o in zip(sizes[:-1], sizes[1:]))


class QNetwork:
    """A Q-network of fixed widths whose parameters are replaced by each broadcast."""

    def __init__(self, sizes, dueling=False):
        self.sizes = list(sizes)
        self.dueling = bool(dueling)
        self.num_params = num_params(self.sizes)
        self.layers = []
        self.params = np.zeros(self.num_params, dtype=np.float32)
        self.load(self.params)

    def load(self, flat):
        """Takes a copy of `flat` (num_params float32 values) as the parameters."""
        flat = np.asarray(flat, dtype=np.float32)
        if flat.shape != (self.num_params,):
            raise ValueError(
                f"parameter vector has {flat.size} values, the network {self.sizes} needs {self.num_params}"
            )
        self.params = flat.copy()
        self.layers = []
        offset = 0
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            w = self.params[offset : offset + fan_in * fan_out].reshape(fan_out, fan_in)
            offset += fan_in * fan_out
            b = self.params[offset : offset + fan_out]
            offset += fan_out
            self.layers.append((np.ascontiguousarray(w.T), b))

    def q_values(self, obs):
        """Q-values of a batch of observations `[n, obs_dim]` -> `[n, num_actions]`."""
        x = np.asarray(obs, dtype=np.float32)
        last = len(self.layers) - 1
        for k, (wt, b) in enumerate(self.layers):
            x = x @ wt + b
            if k < last:
                np.maximum(x, 0.0, out=x)
        if self.dueling:
            x = x[:, :1] + (x[:, 1:] - x[:, 1:].mean(axis=1, keepdims=True, dtype=np.float32))
        return x

    def greedy(self, obs):
        """The greedy action of each observation (the first on ties, as in Rust)."""
        return np.argmax(self.q_values(obs), axis=1)
