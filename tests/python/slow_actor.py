"""A Python actor whose env takes SECONDS per step (a slow simulator): CartPole-v1 behind
a wrapper that sleeps. Usage: slow_actor.py RUN INDEX SECONDS."""

import sys
import time

import gymnasium as gym

import dqn_shm


class Slow(gym.Wrapper):
    def __init__(self, env, seconds):
        super().__init__(env)
        self.seconds = seconds

    def step(self, action):
        time.sleep(self.seconds)
        return self.env.step(action)


def main():
    run, index, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    env = Slow(gym.make("CartPole-v1"), seconds)
    report = dqn_shm.Actor(run, index, env).run(
        lambda g, s: print(f"slow actor: claimed slot {index}", file=sys.stderr, flush=True)
    )
    print(f"slow actor: {report.batches_sent} batches sent", file=sys.stderr)


if __name__ == "__main__":
    main()
