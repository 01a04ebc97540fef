"""Python actors for the dqn-shm Rust learner.

A `dqn_shm.Actor` joins a running `learner train --engine ipc` run over the same
zero-copy iceoryx2 services as the Rust actor: it claims its slot, waits for the
learner's weights, acts epsilon-greedily in any Gymnasium env with a Box observation
and Discrete actions (or a `gymnasium.vector` env, each sub-env its own episode lane)
and streams batches of transitions under the learner's credits. `docs/wire.md` in the
repository is the protocol both sides follow.
"""

from .actor import Actor, ActorError, ActorReport
from .schedule import Schedule, ScheduleError
from .wire import LAYOUT_VERSION

__all__ = [
    "Actor",
    "ActorError",
    "ActorReport",
    "Schedule",
    "ScheduleError",
    "LAYOUT_VERSION",
]
