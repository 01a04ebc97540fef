"""Python actors for the dqn-shm Rust learner.

A `dqn_shm.Actor` joins a running `learner train --engine ipc` run over the same
zero-copy iceoryx2 services as the Rust actor: it claims its slot, waits for the
learner's weights, acts epsilon-greedily in any Gymnasium env with a Box observation
and Discrete actions (or a `gymnasium.vector` env, each sub-env its own episode lane)
and streams batches of transitions under the learner's credits. `docs/wire.md` in the
repository is the protocol both sides follow.

An actor's forward pass is a few tiny matrix products: BLAS worker threads only spin
beside the learner (measured here: they made the learner's train steps a third slower
on 2 cores). Unless the environment says otherwise, importing this package before numpy
keeps numpy's BLAS to one thread.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

from .actor import Actor, ActorError, ActorReport  # noqa: E402 (after the thread limits)
from .schedule import Schedule, ScheduleError  # noqa: E402
from .wire import LAYOUT_VERSION  # noqa: E402

__all__ = [
    "Actor",
    "ActorError",
    "ActorReport",
    "Schedule",
    "ScheduleError",
    "LAYOUT_VERSION",
]
