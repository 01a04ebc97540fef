#!/usr/bin/env python3
"""Records the golden trajectories of CartPole-v1, Acrobot-v1 and MountainCar-v0 from
Gymnasium, the files `tests/tests/golden.rs` replays bit for bit.

    python record_golden.py            # rewrite the three CSVs beside this script
    python record_golden.py --check    # record into memory and compare, byte for byte

Needs gymnasium==1.4.0 and numpy==2.4.6 (the versions the files were recorded with; the
test venv pins them, see tests/python/requirements.txt). Each seed is one episode:
`gymnasium.make(env_id)`, `reset(seed=seed)`, then `step` until terminated or truncated,
with actions from `random.Random(seed)` (two draws per step, `u` then `v`, whatever the
policy uses). README.md beside this script gives the policies and the columns.
"""

import argparse
import csv
import io
import random
import sys
from pathlib import Path

import gymnasium
import numpy

GYMNASIUM = "1.4.0"
NUMPY = "2.4.6"
HERE = Path(__file__).resolve().parent


def cartpole_action(seed, obs, u, v):
    """CartPole's policies by `seed % 4`: random, or a pole controller with some noise."""
    rand = 1 if v < 0.5 else 0
    theta, theta_dot = obs[2], obs[3]
    kind = seed % 4
    if kind in (0, 1):
        return "random", rand
    if kind == 2:
        return "ctrl_e10", rand if u < 0.10 else (1 if theta + 0.5 * theta_dot > 0 else 0)
    th0 = 0.01 if (seed // 4) % 2 == 0 else -0.01
    return "lean_e30", rand if u < 0.30 else (1 if (theta - th0) + 0.5 * theta_dot > 0 else 0)


def pump_action(pump):
    """Acrobot's and MountainCar's policies by `seed % 3`: random, or pumping energy in."""

    def act(seed, obs, u, v):
        rand = int(v * 3)
        kind = seed % 3
        if kind == 0:
            return "random", rand
        name, noise = ("pump_e10", 0.10) if kind == 1 else ("pump_e40", 0.40)
        return name, rand if u < noise else pump(obs)

    return act


ENVS = {
    "cartpole": {
        "id": "CartPole-v1",
        "seeds": range(20),
        "state": ["x", "x_dot", "theta", "theta_dot"],
        "obs": ["obs_x", "obs_x_dot", "obs_theta", "obs_theta_dot"],
        "act": cartpole_action,
        # The CartPole file was written with `\n` rows and the reward as Python prints it.
        "newline": "\n",
        "reward": repr,
    },
    "acrobot": {
        "id": "Acrobot-v1",
        "seeds": range(30),
        "state": ["s0", "s1", "s2", "s3"],
        "obs": [f"obs_{j}" for j in range(6)],
        "act": pump_action(lambda obs: 2 if obs[5] > 0 else 0),
        "newline": "\r\n",
        "reward": lambda r: "%.17g" % r,
    },
    "mountaincar": {
        "id": "MountainCar-v0",
        "seeds": range(30),
        "state": ["s0", "s1"],
        "obs": ["obs_0", "obs_1"],
        "act": pump_action(lambda obs: 2 if obs[1] >= 0 else 0),
        "newline": "\r\n",
        "reward": lambda r: "%.17g" % r,
    },
}


def record(spec):
    """One env's CSV, as text."""
    out = io.StringIO(newline="")
    writer = csv.writer(out, lineterminator=spec["newline"])
    writer.writerow(
        ["seed", "policy", "step", "action"]
        + [f"{s}_before" for s in spec["state"]]
        + [f"{s}_after" for s in spec["state"]]
        + spec["obs"]
        + ["reward", "terminated", "truncated"]
    )
    for seed in spec["seeds"]:
        env = gymnasium.make(spec["id"])
        obs, _ = env.reset(seed=seed)
        rng = random.Random(seed)
        step = 0
        while True:
            u, v = rng.random(), rng.random()
            policy, action = spec["act"](seed, obs, u, v)
            before = [float(x) for x in env.unwrapped.state]
            obs, reward, terminated, truncated, _ = env.step(action)
            after = [float(x) for x in env.unwrapped.state]
            writer.writerow(
                [seed, policy, step, action]
                + ["%.17g" % x for x in before + after]
                + ["%.9g" % x for x in obs]
                + [spec["reward"](float(reward)), int(terminated), int(truncated)]
            )
            step += 1
            if terminated or truncated:
                break
        env.close()
    return out.getvalue()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check", action="store_true", help="compare with the files instead of writing them"
    )
    args = parser.parse_args()
    versions = (gymnasium.__version__, numpy.__version__)
    if versions != (GYMNASIUM, NUMPY):
        sys.exit(
            f"record_golden.py: needs gymnasium {GYMNASIUM} and numpy {NUMPY}, "
            f"found {versions[0]} and {versions[1]}"
        )
    differ = []
    for name, spec in ENVS.items():
        path = HERE / f"{name}_golden.csv"
        text = record(spec)
        if args.check:
            if not path.is_file() or path.read_bytes() != text.encode():
                differ.append(path.name)
        else:
            path.write_bytes(text.encode())
            print(f"wrote {path} ({text.count(spec['newline']) - 1} steps)")
    if differ:
        sys.exit(f"record_golden.py: Gymnasium records other rows than {', '.join(differ)}")
    if args.check:
        print("the golden files are what Gymnasium records")


if __name__ == "__main__":
    main()
