"""A Python actor of the Rust learner: the same protocol as actor/src/lib.rs (docs/wire.md).

Connect (open the run's services, wait for the learner's subscriber and first weights),
claim the slot, then loop: wait for a credit, take the newest weights, step the env for
one batch written straight into a loaned shared-memory sample, send it and wake the
learner. A stop order, a SIGTERM/SIGINT or the learner's death ends the loop; the last
message (batches sent) frees the slot.
"""

import ctypes
import dataclasses
import math
import re
import signal
import time

import numpy as np

from . import wire
from .qnet import QNetwork, layer_sizes
from .schedule import Schedule

# How long an idle actor sleeps on its credits event before it looks at the learner.
IDLE_WAIT_MS = 200
# Transitions in a row with non-finite values after which the env is deemed broken.
MAX_CONSECUTIVE_REJECTS = 100

# The record fields `_step_batch` returns, in its order.
RECORD_COLUMNS = ("obs", "next_obs", "action", "reward", "terminated", "truncated", "steps", "priority")


class ActorError(Exception):
    """Why the actor stopped: no learner, learner gone, refused, incompatible, bad env."""


@dataclasses.dataclass
class ActorReport:
    """What an actor did, returned when it exits."""

    batches_sent: int = 0
    env_steps: int = 0
    weight_updates: int = 0
    rejected: int = 0
    policy_version: int = 0
    generation: int = 0
    interrupted: bool = False
    seconds: float = 0.0

    @property
    def env_steps_per_second(self):
        return self.env_steps / self.seconds if self.seconds > 0 else 0.0


def monotonic_ns():
    """CLOCK_MONOTONIC in ns: the clock the learner subtracts send times from."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def process_alive(pid):
    """True while process `pid` runs (a zombie counts as dead), as the Rust actor checks."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
    except OSError:
        return False
    state = stat[stat.rfind(")") + 1 :].split()
    return bool(state) and state[0] not in ("Z", "X", "x")


class _Stop:
    """SIGTERM and SIGINT ask the actor to finish (it still sends its last message)."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def install(self):
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: the caller handles signals
                pass

    def restore(self):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _handle(self, _signum, _frame):
        self.requested = True


SUPPORTED_SPACES = (
    "a Box observation (any shape, integer or float values: flattened to f32) and "
    f"Discrete(n) actions from 0, 2 <= n <= {wire.MAX_ACTIONS}"
)


def _check_spaces(env, vector):
    """(observation length, number of actions) of an env this actor can feed a run
    with; anything else is refused before a slot is claimed, naming what is supported."""
    import gymnasium as gym

    obs_space = env.single_observation_space if vector else env.observation_space
    act_space = env.single_action_space if vector else env.action_space
    if not isinstance(obs_space, gym.spaces.Box):
        raise ActorError(
            f"the env's observation space {obs_space} is not supported: this actor takes {SUPPORTED_SPACES}"
        )
    if not (np.issubdtype(obs_space.dtype, np.floating) or np.issubdtype(obs_space.dtype, np.integer)):
        raise ActorError(
            f"the env's observations are {obs_space.dtype} values: this actor takes {SUPPORTED_SPACES}"
        )
    if (
        not isinstance(act_space, gym.spaces.Discrete)
        or int(act_space.start) != 0
        or not 2 <= int(act_space.n) <= wire.MAX_ACTIONS
    ):
        raise ActorError(
            f"the env's action space {act_space} is not supported: this actor takes {SUPPORTED_SPACES}"
        )
    obs_dim = int(np.prod(obs_space.shape))
    if not 1 <= obs_dim <= wire.MAX_OBS_WIDTH:
        raise ActorError(
            f"the env's observations have {obs_dim} values; a transition carries 1 to {wire.MAX_OBS_WIDTH}"
        )
    return obs_dim, int(act_space.n)


def _env_id(env):
    spec = getattr(env, "spec", None)
    return getattr(spec, "id", None)


class Actor:
    """One actor of run `run` in slot `index`, stepping `env`.

    `env` is a Gymnasium env id (made here, `num_envs` > 1 makes a vector env of that
    many copies, each its own episode lane) or an env object (a `gymnasium.Env`, or a
    `gymnasium.vector.VectorEnv` in SAME_STEP autoreset mode). `hidden` must be the
    learner's `--hidden`, `dueling` its `--dueling`, `batch_size` its `--actor-batch`. Its
    steps go unscored: with `--initial-priority actor` the learner starts them at its
    largest priority.
    """

    def __init__(
        self,
        run,
        index,
        env="CartPole-v1",
        *,
        num_envs=1,
        schedule="linear:4000,end=0.02",
        seed=0,
        batch_size=64,
        hidden=(128, 128),
        dueling=False,
        connect_timeout=30.0,
    ):
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", str(run)):
            raise ValueError(f"run id {run!r} must be 1-64 of [A-Za-z0-9_-]")
        if not 0 <= int(index) < wire.MAX_ACTORS:
            raise ValueError(f"index {index} must be below {wire.MAX_ACTORS}")
        if not 1 <= int(batch_size) <= 4096:
            raise ValueError(f"batch size {batch_size} must be in 1..=4096")
        if not 1 <= int(num_envs) <= wire.MAX_LANES:
            raise ValueError(f"num_envs {num_envs} must be in 1..={wire.MAX_LANES}")
        if any(int(h) < 1 for h in hidden) or not hidden:
            raise ValueError(f"hidden widths {hidden} must be one or more widths >= 1")
        if not (math.isfinite(connect_timeout) and 0 < connect_timeout <= 86400):
            raise ValueError(f"connect timeout {connect_timeout} must be in (0, 86400] s")
        self.run_id = str(run)
        self.index = int(index)
        self.schedule = schedule if isinstance(schedule, Schedule) else Schedule(schedule)
        self.seed = int(seed)
        self.batch_size = int(batch_size)
        self.hidden = [int(h) for h in hidden]
        self.connect_timeout = float(connect_timeout)
        self._make_env(env, int(num_envs))
        if self.batch_size % self.lanes != 0:
            raise ValueError(
                f"batch size {self.batch_size} must be a multiple of the {self.lanes} env lanes"
            )
        self.dueling = bool(dueling)
        sizes = layer_sizes(self.obs_dim, self.hidden, self.num_actions, self.dueling)
        self.net = QNetwork(sizes, self.dueling)
        self._stop = _Stop()

    # -- the env ------------------------------------------------------------------------

    def _make_env(self, env, num_envs):
        import gymnasium as gym

        if isinstance(env, str):
            if num_envs > 1:
                env = gym.make_vec(
                    env,
                    num_envs=num_envs,
                    vectorization_mode="sync",
                    vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
                )
            else:
                env = gym.make(env)
        self.vector = isinstance(env, gym.vector.VectorEnv)
        if self.vector:
            mode = env.metadata.get("autoreset_mode")
            if mode != gym.vector.AutoresetMode.SAME_STEP:
                raise ActorError(
                    f"a vector env must autoreset in SAME_STEP mode (this one: {mode}), so that "
                    "every step gives one transition per lane"
                )
        self.env = env
        self.lanes = env.num_envs if self.vector else 1
        self.obs_dim, self.num_actions = _check_spaces(env, self.vector)
        # Batches are records of the env's width (the run's, checked against its weights).
        self._record = wire.record_dtype(self.obs_dim)
        self._stride = wire.record_stride(self.obs_dim)
        self.gym_id = _env_id(env) or type(env).__name__

    def _reset(self, generation):
        """The first reset, seeded from (seed, index, generation); later episodes follow
        the env's own random stream."""
        env_seed = int(np.random.SeedSequence([self.seed, self.index, generation]).generate_state(1)[0])
        obs, _ = self.env.reset(seed=env_seed)
        return np.asarray(obs, dtype=np.float32).reshape(self.lanes, self.obs_dim)

    def _reset_again(self):
        obs, _ = self.env.reset()
        return np.asarray(obs, dtype=np.float32).reshape(self.lanes, self.obs_dim)

    # -- the link -----------------------------------------------------------------------

    def _open_until(self, what, opener, start):
        while True:
            try:
                return opener()
            except Exception as e:  # iceoryx2 raises one exception class per failure
                if time.monotonic() - start >= self.connect_timeout:
                    raise ActorError(
                        f"no learner for run '{self.run_id}' within {time.monotonic() - start:.1f} s: {what}: {e!r}"
                    ) from None
                if self._stop.requested:
                    raise ActorError("stopped by a signal while connecting") from None
                time.sleep(0.005)

    def _connect(self):
        import iceoryx2 as iox2

        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        names = wire.service_names(self.run_id, self.index)
        node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        start = time.monotonic()

        def pubsub(name, payload, header=None):
            b = node.service_builder(iox2.ServiceName.new(names[name])).publish_subscribe(payload)
            if header is not None:
                b = b.user_header(header)
            return b.open()

        def event(name):
            return node.service_builder(iox2.ServiceName.new(names[name])).event().open()

        t_service = self._open_until(
            "transitions service",
            lambda: pubsub("transitions", iox2.Slice[ctypes.c_float], wire.BatchHeader),
            start,
        )
        w_service = self._open_until(
            "weights service",
            lambda: pubsub("weights", iox2.Slice[ctypes.c_float], wire.WeightsHeader),
            start,
        )
        d_service = self._open_until("data-ready service", lambda: event("data_ready"), start)
        c_service = self._open_until(
            "credits service",
            lambda: pubsub("credits", iox2.Slice[wire.SlotCredit], wire.CreditsHeader),
            start,
        )
        slots = t_service.static_config.max_publishers
        if self.index >= slots:
            raise ActorError(
                f"slot {self.index} refused: the run has {slots} actor slots, 0 to {slots - 1}"
            )
        r_service = self._open_until("credits-ready service", lambda: event("credits_ready"), start)
        try:
            self._batches = (
                t_service.publisher_builder()
                .initial_max_slice_len(self.batch_size * self._stride)
                .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
                .create()
            )
            self._weights = w_service.subscriber_builder().create()
            self._credits = c_service.subscriber_builder().create()
            self._data_ready = d_service.notifier_builder().create()
            self._credits_ready = r_service.listener_builder().create()
        except Exception as e:
            if t_service.dynamic_config.number_of_publishers >= slots:
                raise ActorError(f"run '{self.run_id}' has {slots} actor slots and all are in use") from None
            raise ActorError(f"opening the run's ports failed: {e!r}") from None
        while t_service.dynamic_config.number_of_subscribers == 0:
            if time.monotonic() - start >= self.connect_timeout:
                raise ActorError(f"no learner for run '{self.run_id}': its subscriber never appeared")
            time.sleep(0.005)
        self._iox2 = iox2
        self._node = node
        self._services = (t_service, w_service, d_service, c_service, r_service)
        self._me = wire.node_words(node.id.value)
        self._learner_pid = 0
        self._granted = 0
        self._owner = (0, 0)
        self._credit_stop = False
        self._credits_seen = False

    def _check_learner(self):
        pid = self._learner_pid
        if pid and not process_alive(pid):
            raise ActorError(f"learner gone: learner process {pid} exited")

    def _newest_credits(self):
        """The newest credits' header and this slot's part (None: the run has no such
        slot), or None when none arrived."""
        newest = None
        while True:
            sample = self._credits.receive()
            if sample is None:
                break
            newest = sample
        if newest is None:
            return None
        h = wire.CreditsHeader.from_buffer_copy(newest.user_header().contents)
        if h.layout != wire.LAYOUT_VERSION:
            raise ActorError(
                f"incompatible learner: it sends credit layout {h.layout}, this actor speaks {wire.LAYOUT_VERSION}"
            )
        # The binding reports a slice's length in bytes (iceoryx2 issue #1533): accept both.
        got = newest.header.number_of_elements
        size = ctypes.sizeof(wire.SlotCredit)
        if h.slots > wire.MAX_ACTORS or got not in (h.slots, h.slots * size):
            raise ActorError(
                f"incompatible learner: its credits announce {h.slots} slots and carry {got}"
            )
        mine = None
        if self.index < h.slots:
            mine = wire.SlotCredit.from_address(newest.payload_ptr + self.index * size)
            mine = wire.SlotCredit.from_buffer_copy(mine)
        self._credits_seen = True
        self._granted = mine.granted if mine else 0
        self._owner = tuple(mine.owner) if mine else (0, 0)
        self._credit_stop = h.stop != 0
        if h.learner_pid:
            self._learner_pid = h.learner_pid
        return (h, mine)

    def _sleep_on_credits(self):
        try:
            self._credits_ready.timed_wait(self._iox2.Duration.from_millis(IDLE_WAIT_MS))
        except self._iox2.ListenerWaitError:
            pass  # a signal cut the wait short: a wake-up

    def _poll_weights(self, current):
        """('stop' | 'unchanged' | header) after loading weights newer than `current`."""
        newest = None
        while True:
            sample = self._weights.receive()
            if sample is None:
                break
            newest = sample
        if newest is None:
            return "unchanged"
        h = wire.WeightsHeader.from_buffer_copy(newest.user_header().contents)
        if h.layout != wire.LAYOUT_VERSION:
            raise ActorError(
                f"incompatible learner: it sends message layout {h.layout}, this actor speaks {wire.LAYOUT_VERSION}"
            )
        self._learner_pid = h.learner_pid
        self._check_env(h)
        if h.stop:
            return "stop"
        if h.version <= current:
            return "unchanged"
        n = self.net.num_params
        # The binding reports a slice's length in bytes (iceoryx2 issue #1533): accept both.
        got = newest.header.number_of_elements
        if got not in (n, n * ctypes.sizeof(ctypes.c_float)):
            raise ActorError(
                f"incompatible learner: its network has {got} parameters, this actor's "
                f"--hidden {','.join(map(str, self.hidden))} gives {n} (give the learner's --hidden)"
            )
        flat = np.ctypeslib.as_array((ctypes.c_float * n).from_address(newest.payload_ptr))
        self.net.load(flat)
        return h

    def _check_env(self, h):
        """Refuses a run on another env; remembers the code to claim with: the run's own
        for an external run, else this env's built-in code."""
        own = wire.BUILTIN_CODES.get(self.gym_id, wire.EXTERNAL_CODE)
        run_env = wire.ENV_NAMES.get(h.env, f"env code {h.env}")
        same_sizes = h.obs_dim == self.obs_dim and h.num_actions == self.num_actions
        if not same_sizes or (h.env != wire.EXTERNAL_CODE and h.env != own):
            raise ActorError(
                f"incompatible learner: run '{self.run_id}' learns {run_env} with {h.obs_dim} "
                f"observation values and {h.num_actions} actions; this actor steps {self.gym_id} "
                f"with {self.obs_dim} and {self.num_actions}"
            )
        self._run_env_code = h.env

    def _header(self, kind, generation, **fields):
        """A header of this actor's slot; `fields` fill the rest."""
        return wire.BatchHeader(
            layout=wire.LAYOUT_VERSION,
            kind=kind,
            actor=self.index,
            generation=generation,
            lanes=self.lanes,
            **fields,
        )

    def _send(self, header, count, fill=None):
        sample = self._batches.loan_slice_uninit(count * self._stride)
        if fill is not None and count:
            view = np.ctypeslib.as_array(
                (ctypes.c_uint8 * (count * self._record.itemsize)).from_address(sample.payload_ptr)
            ).view(self._record)
            fill(view)
        header.node[0], header.node[1] = self._me
        header.send_time_ns = monotonic_ns()
        ctypes.memmove(sample.user_header_ptr, ctypes.byref(header), ctypes.sizeof(header))
        sample.assume_init().send()
        self._data_ready.notify()

    def _claim(self):
        h = self._header(
            wire.KIND_CLAIM,
            wire.ASSIGN_GENERATION,
            batch_size=self.batch_size,
            num_params=self.net.num_params,
            head=wire.HEAD_DUELING if self.dueling else wire.HEAD_Q,
            env=self._run_env_code,
            obs_dim=self.obs_dim,
            num_actions=self.num_actions,
        )
        self._send(h, 0)
        start = time.monotonic()
        i = self.index
        while True:
            c = self._newest_credits()
            if c is not None:
                h, mine = c
                if mine is None:
                    raise ActorError(
                        f"slot {i} refused: the run has {h.slots} actor slots, 0 to {h.slots - 1}"
                    )
                if tuple(mine.owner) == self._me:
                    return mine.generation, mine.steps
                if tuple(mine.refused) == self._me:
                    reason = wire.REFUSALS.get(mine.refusal, f"reason code {mine.refusal}")
                    raise ActorError(f"slot {i} refused: {reason}")
            self._check_learner()
            if self._stop.requested:
                raise ActorError("stopped by a signal while claiming")
            if time.monotonic() - start >= self.connect_timeout:
                raise ActorError(f"no learner for run '{self.run_id}': it did not answer the slot claim")
            self._sleep_on_credits()

    def _wait_for_weights(self):
        start = time.monotonic()
        while True:
            got = self._poll_weights(0)
            if got == "stop":
                raise ActorError(f"learner gone: run '{self.run_id}' was stopping when this actor joined")
            if got != "unchanged":
                return got
            if time.monotonic() - start >= self.connect_timeout:
                raise ActorError(f"no learner for run '{self.run_id}': no weights published")
            self._check_learner()
            if self._stop.requested:
                raise ActorError("stopped by a signal while waiting for weights")
            time.sleep(0.001)

    def _wait_for_credit(self, seq):
        """'granted' or 'stop' (the learner's order, or a signal)."""
        while True:
            if self._stop.requested:
                return "signal"
            self._newest_credits()
            if self._credit_stop:
                return "stop"
            if self._credits_seen and self._owner != self._me:
                raise ActorError(
                    f"slot {self.index} was taken from this actor (the learner declared it stalled or lost)"
                )
            if seq < self._granted:
                return "granted"
            self._check_learner()
            self._sleep_on_credits()

    # -- acting -------------------------------------------------------------------------

    def _step_batch(self, slot_steps):
        """Steps the env for one batch; returns its columns and the epsilon at its end."""
        b, k, d = self.batch_size, self.lanes, self.obs_dim
        obs = np.zeros((b, d), np.float32)
        nxt = np.zeros((b, d), np.float32)
        act = np.zeros(b, np.uint32)
        rew = np.zeros(b, np.float32)
        term = np.zeros(b, np.uint8)
        trunc = np.zeros(b, np.uint8)
        steps = np.ones(b, np.uint16)
        # Unscored: the header says so, and the learner starts them at its largest priority.
        priority = np.zeros(b, np.float32)
        filled, rejects, eps = 0, 0, 0.0
        while filled < b:
            t = slot_steps + self._steps
            eps = self.schedule.epsilon(t)
            actions = self.net.greedy(self._obs)
            explore = self.rng.random(k) < eps
            if explore.any():
                actions = np.where(explore, self.rng.integers(0, self.num_actions, k), actions)
            if self.vector:
                o2, r, te, tr, info = self.env.step(actions)
                o2 = np.asarray(o2, np.float32).reshape(k, d)
                done = np.logical_or(te, tr)
                final = o2.copy()
                if done.any():
                    for lane in np.flatnonzero(done):
                        final[lane] = np.asarray(info["final_obs"][lane], np.float32).reshape(d)
            else:
                o2, r, te, tr, _ = self.env.step(int(actions[0]))
                o2 = np.asarray(o2, np.float32).reshape(1, d)
                te, tr = np.array([te]), np.array([tr])
                done = np.logical_or(te, tr)
                final = o2
            r = np.asarray(r, np.float32).reshape(k)
            ok = np.isfinite(self._obs).all() and np.isfinite(final).all() and np.isfinite(r).all()
            self._steps += k
            if not ok:
                # Counted, never sent; the episodes are abandoned (as the Rust actor does).
                self._rejected += k
                rejects += 1
                if rejects >= MAX_CONSECUTIVE_REJECTS:
                    raise ActorError(f"{rejects} steps in a row had non-finite values")
                self._obs = self._reset_again()
                continue
            rejects = 0
            rows = slice(filled, filled + k)
            obs[rows] = self._obs
            nxt[rows] = final
            act[rows] = actions
            rew[rows] = r
            term[rows] = np.asarray(te, bool)
            trunc[rows] = np.asarray(tr, bool)
            filled += k
            if self.vector:
                self._obs = o2
            elif done[0]:
                self._obs = self._reset_again()
            else:
                self._obs = o2
        return (obs, nxt, act, rew, term, trunc, steps, priority), eps

    def run(self, on_claimed=None):
        """Acts until the learner says stop, a signal does, or the learner dies (an
        `ActorError`); returns an `ActorReport`."""
        self._stop.install()
        try:
            return self._run(on_claimed)
        finally:
            self._stop.restore()

    def _run(self, on_claimed):
        report = ActorReport()
        self._connect()
        first = self._wait_for_weights()
        report.policy_version = first.version
        report.weight_updates = 1
        generation, steps = self._claim()
        report.generation = generation
        if on_claimed is not None:
            on_claimed(generation, steps)
        self.rng = np.random.default_rng([self.seed, self.index, generation])
        self._steps = 0
        self._rejected = 0
        self._obs = self._reset(generation)
        started = time.monotonic()
        while True:
            credit = self._wait_for_credit(report.batches_sent)
            if credit == "signal":
                report.interrupted = True
                break
            if credit == "stop":
                break
            staleness = 0
            got = self._poll_weights(report.policy_version)
            if got == "stop":
                break
            if got != "unchanged":
                report.policy_version = got.version
                report.weight_updates += 1
                staleness = max(0, monotonic_ns() - got.publish_time_ns)
            cols, eps = self._step_batch(steps)
            header = self._header(
                wire.KIND_DATA,
                generation,
                seq=report.batches_sent,
                rejected=self._rejected,
                policy_version=report.policy_version,
                weight_staleness_ns=staleness,
                env_steps=steps + self._steps,
                epsilon=eps,
                count=self.batch_size,
            )

            def fill(view, cols=cols):
                for name, col in zip(RECORD_COLUMNS, cols):
                    view[name] = col
                if "pad" in view.dtype.names:
                    view["pad"] = 0.0

            self._send(header, self.batch_size, fill)
            report.batches_sent += 1
        report.env_steps = self._steps
        report.rejected = self._rejected
        report.seconds = time.monotonic() - started
        if report.interrupted:
            self._check_learner()
        last = self._header(
            wire.KIND_LAST,
            generation,
            seq=report.batches_sent,
            env_steps=steps + self._steps,
            rejected=self._rejected,
        )
        self._send(last, 0)
        return report
