"""`dqn-shm-actor`: one Python actor of a running learner, from the command line."""

import argparse
import sys

from .actor import Actor, ActorError
from .schedule import Schedule, ScheduleError


def _schedule(text):
    try:
        return Schedule(text)
    except ScheduleError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _hidden(text):
    try:
        widths = [int(w) for w in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a list of widths like 128,128") from None
    return widths


def _int_in(name, lo, hi):
    """An argparse type: an integer in [lo, hi], refused with a usage error otherwise."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{v} is not in [{lo}, {hi}]")
        return v

    parse.__name__ = name
    return parse


def _seconds(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number of seconds") from None
    if not (v > 0 and v <= 86400):
        raise argparse.ArgumentTypeError(f"{text} is not a number of seconds in (0, 86400]")
    return v


def parser():
    p = argparse.ArgumentParser(
        prog="dqn-shm-actor",
        description="A Python actor of a running `learner train --engine ipc` run: steps a "
        "Gymnasium env and streams its transitions to the learner over iceoryx2.",
    )
    p.add_argument("--run", required=True, help="run id of the learner (printed by learner train)")
    p.add_argument("--index", required=True, type=int, help="this actor's slot, unique within the run")
    p.add_argument("--env", default="CartPole-v1", help="Gymnasium env id (default CartPole-v1)")
    p.add_argument("--num-envs", type=_int_in("count", 1, 1 << 16), default=1, help="copies stepped as one vector env, each its own episode lane")
    p.add_argument("--schedule", type=_schedule, default=Schedule("linear:4000,end=0.02"), help="epsilon schedule, as the Rust actor's --schedule")
    p.add_argument("--seed", type=_int_in("seed", 0, 2**64 - 1), default=0, help="root seed (the actor's streams derive from it and the index)")
    p.add_argument("--batch-size", type=_int_in("size", 1, 1 << 20), default=64, help="transitions per batch: the learner's --actor-batch")
    p.add_argument("--hidden", type=_hidden, default=[128, 128], help="hidden widths: the learner's --hidden")
    p.add_argument("--dueling", action="store_true", help="a dueling head: the learner's --dueling")
    p.add_argument("--connect-timeout", type=_seconds, default=30.0, help="seconds to wait for the learner")
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    tag = f"python actor {args.index}"
    try:
        actor = Actor(
            args.run,
            args.index,
            args.env,
            num_envs=args.num_envs,
            schedule=args.schedule,
            seed=args.seed,
            batch_size=args.batch_size,
            hidden=args.hidden,
            dueling=args.dueling,
            connect_timeout=args.connect_timeout,
        )
    except ValueError as e:
        print(f"{tag}: usage: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # gymnasium cannot make the env, or its spaces do not fit
        print(f"{tag}: usage: --env {args.env}: {e}", file=sys.stderr)
        return 2

    def claimed(generation, steps):
        print(
            f"{tag}: claimed slot {args.index} as generation {generation}; its schedule continues at env step {steps}",
            file=sys.stderr,
            flush=True,
        )

    try:
        r = actor.run(claimed)
    except ActorError as e:
        print(f"{tag}: {e}", file=sys.stderr)
        return 1
    print(
        f"{tag}: {r.batches_sent} batches sent, {r.env_steps} env steps "
        f"({r.env_steps_per_second:.0f}/s, {r.rejected} transitions refused as non-finite), "
        f"{r.weight_updates} weight updates, last policy version {r.policy_version}"
        + (", stopped by a signal" if r.interrupted else ""),
        file=sys.stderr,
    )
    # As the Rust actor: 130 when a signal stopped it (its last message was still sent).
    return 130 if r.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
