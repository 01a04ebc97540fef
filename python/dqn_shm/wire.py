"""The wire types and constants of docs/wire.md, as ctypes structures, and the records
transitions travel as.

iceoryx2 matches a service's types by name, size and alignment: each structure's
`type_name()` is the name the Rust side gives the same type (`#[type_name(...)]` in
common/wire/src/messages.rs). `LAYOUT_VERSION` guards what iceoryx2 does not compare
(the meaning of the fields). A batch's payload is f32 words: records of the run's
observation width D (common/wire/src/record.rs), each `record_stride(D)` words.
"""

import ctypes

import numpy as np

LAYOUT_VERSION = 11
MAX_ACTORS = 256
MAX_OBS_WIDTH = 4096
MAX_ACTIONS = 256
MAX_LANES = 1024
ASSIGN_GENERATION = 0xFFFF_FFFF

KIND_DATA = 0
KIND_CLAIM = 1
KIND_LAST = 2

REFUSALS = {
    1: "another live actor owns the slot",
    2: "its batch size is not the run's (give the learner's --actor-batch as --batch-size)",
    3: "its network is not the run's (give the learner's --hidden, and --dueling if it has it)",
    4: "the run has no such slot",
    5: "the run learns another environment",
    6: "the slot is one of the run's remote (Zenoh) slots",
    7: "the claim did not carry the run secret's tag (remote actors only)",
}

# Wire codes of the learner's built-in envs, by Gymnasium id; any other env joins a run
# started with `--env external` under EXTERNAL_CODE.
BUILTIN_CODES = {"CartPole-v1": 1, "Acrobot-v1": 2, "MountainCar-v0": 3}
EXTERNAL_CODE = 100

# Claim header's `head`: a plain Q head, or a dueling one (the last layer gives V, then A).
HEAD_Q = 0
HEAD_DUELING = 1
ENV_NAMES = {1: "CartPole-v1", 2: "Acrobot-v1", 3: "MountainCar-v0", 100: "an external env"}


# A record: a 4-word head (action u32, reward f32, terminated u8, truncated u8, steps u16,
# priority f32), then obs (D f32), next_obs (D f32), then zeros to a multiple of 16 words.
RECORD_HEAD_WORDS = 4
RECORD_LINE_WORDS = 16
RECORD_HEAD = {"action": 0, "reward": 4, "terminated": 8, "truncated": 9, "steps": 10, "priority": 12}


def record_stride(dim):
    """f32 words per record of `dim` observation values: whole 64-byte lines."""
    words = RECORD_HEAD_WORDS + 2 * dim
    return -(-words // RECORD_LINE_WORDS) * RECORD_LINE_WORDS


def record_dtype(dim):
    """A numpy structured dtype of one record of `dim` values (its padding a field, so
    that it can be zeroed)."""
    stride = record_stride(dim)
    names = ["action", "reward", "terminated", "truncated", "steps", "priority", "obs", "next_obs"]
    formats = ["<u4", "<f4", "u1", "u1", "<u2", "<f4", ("<f4", (dim,)), ("<f4", (dim,))]
    offsets = [*RECORD_HEAD.values(), 4 * RECORD_HEAD_WORDS, 4 * (RECORD_HEAD_WORDS + dim)]
    pad = stride - RECORD_HEAD_WORDS - 2 * dim
    if pad:
        names.append("pad")
        formats.append(("<f4", (pad,)))
        offsets.append(4 * (RECORD_HEAD_WORDS + 2 * dim))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": 4 * stride})


class BatchHeader(ctypes.Structure):
    """Header of a claim, a batch of transitions, or an actor's last message."""

    _fields_ = [
        ("layout", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("actor", ctypes.c_uint32),
        ("generation", ctypes.c_uint32),
        ("node", ctypes.c_uint64 * 2),
        ("seq", ctypes.c_uint64),
        ("rejected", ctypes.c_uint64),
        ("policy_version", ctypes.c_uint64),
        ("send_time_ns", ctypes.c_uint64),
        ("weight_staleness_ns", ctypes.c_uint64),
        ("env_steps", ctypes.c_uint64),
        ("epsilon", ctypes.c_double),
        ("count", ctypes.c_uint32),
        ("batch_size", ctypes.c_uint32),
        ("num_params", ctypes.c_uint64),
        ("env", ctypes.c_uint32),
        ("obs_dim", ctypes.c_uint32),
        ("num_actions", ctypes.c_uint32),
        ("lanes", ctypes.c_uint32),
        # Claim: the network head (HEAD_Q, HEAD_DUELING). Data: 1 when priorities are scored.
        ("head", ctypes.c_uint32),
        ("scored", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "dqn::BatchHeader"


class WeightsHeader(ctypes.Structure):
    """Header of a weights broadcast (the payload: the flat f32 parameters)."""

    _fields_ = [
        ("layout", ctypes.c_uint32),
        ("stop", ctypes.c_uint32),
        ("learner_pid", ctypes.c_uint32),
        ("env", ctypes.c_uint32),
        ("obs_dim", ctypes.c_uint32),
        ("num_actions", ctypes.c_uint32),
        ("version", ctypes.c_uint64),
        ("updates", ctypes.c_uint64),
        ("publish_time_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name():
        return "dqn::WeightsHeader"


class CreditsHeader(ctypes.Structure):
    """Header of the credits (the latest value wins): one SlotCredit per slot follows."""

    _fields_ = [
        ("layout", ctypes.c_uint32),
        ("stop", ctypes.c_uint32),
        ("learner_pid", ctypes.c_uint32),
        ("slots", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "dqn::CreditsHeader"


class SlotCredit(ctypes.Structure):
    """One slot's credit, owner and last refusal."""

    _fields_ = [
        ("granted", ctypes.c_uint64),
        ("owner", ctypes.c_uint64 * 2),
        ("steps", ctypes.c_uint64),
        ("refused", ctypes.c_uint64 * 2),
        ("generation", ctypes.c_uint32),
        ("refusal", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name():
        return "dqn::SlotCredit"


def service_names(run, index):
    """The run's five service names (docs/wire.md), this slot's credits event among them."""
    return {
        "transitions": f"dqn/{run}/transitions",
        "weights": f"dqn/{run}/weights",
        "credits": f"dqn/{run}/credits",
        "data_ready": f"dqn/{run}/data-ready",
        "credits_ready": f"dqn/{run}/credits-ready/{index}",
    }


def node_words(node_id):
    """A 128-bit iceoryx2 node id as the two little-endian words of the wire."""
    return (node_id & 0xFFFF_FFFF_FFFF_FFFF, node_id >> 64)


def layout_table():
    """Name, size and alignment of every wire type, and each field's offset: what the
    Rust side must agree with (tests/tests/python_actor.rs compares them)."""
    table = {}
    for t in (BatchHeader, WeightsHeader, CreditsHeader, SlotCredit):
        fields = {name: getattr(t, name).offset for name, _ in t._fields_}
        table[t.type_name()] = {
            "size": ctypes.sizeof(t),
            "align": ctypes.alignment(t),
            "fields": fields,
        }
    return table


def record_table(dims=(1, 4, 6, 7, 8, 128, 4096)):
    """The record layout: head offsets, where obs starts, and the stride in bytes at each
    of `dims` (tests/tests/python_actor.rs compares them with the Rust side's)."""
    return {
        "head": RECORD_HEAD,
        "obs": 4 * RECORD_HEAD_WORDS,
        "max_width": MAX_OBS_WIDTH,
        "strides": {str(d): record_dtype(d).itemsize for d in dims},
    }
