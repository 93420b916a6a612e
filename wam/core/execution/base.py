"""The :class:`ExecutionPolicy` interface, its validation errors and the shared timeline helpers.

Time is counted in control steps ``t = 0, 1, ...`` of one episode (settle steps excluded; LIBERO runs at
20 Hz, so a step is 50 ms). A chunk is an ``(H, 7) float32`` array of unnormalised actions. The runner
(``eval.episode.run_episode``) owns latency; an execution policy owns the choice of actions. Per step::

    if a chunk in flight arrives at t:   execution.receive(chunk, query_step, t, chunk_id)
    if nothing is in flight and execution.wants_query(t):
        chunk = execution.query(policy, obs, t, expected_delay)    # usable from t + d on
        (d = 0: received at once, at this same step t)
    action = execution.action(t)                                   # (7,), and execution.source

At most one query is in flight at a time (one inference server): ``wants_query`` is asked only when
nothing is in flight, so a scheme that wants a chunk every step (temporal ensembling) gets one every
``max(d, 1)`` steps under a delay ``d``.

Shared conventions (each subclass documents its own choices on top):

* **Hold**: when nothing may run (a query in flight and no chunk to continue, or every chunk used up),
  the action is zero motion with the last gripper command kept (``-1``, open, at the start of an
  episode: the settle steps' command). Its source is ``(-1, -1)``.
* **Alignment**: position ``i`` of a chunk queried at step ``q`` is meant for step ``q + i`` (its
  *origin* is ``q``). The one exception is a chunk that found nothing executing when it was queried
  (the first chunk of an episode): the robot held still while it was computed, so its position 0 still
  matches the robot's state and its origin is its arrival step.
* **Source**: after ``action(t)``, :attr:`ExecutionPolicy.source` is ``(chunk_id, index)`` of the chunk
  position the action came from (the newest contributing chunk for a blended action), ``(-1, -1)`` for
  a hold.

Validation (:meth:`ExecutionPolicy.configure`) runs before any episode with what is known up front
(the delay, the staleness, and the policy's declared ``horizon`` when it has one) and again on the
first chunk with its real length; every violation is an :class:`ExecutionConfigError` naming the
parameter.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from wam.core.policy_interface import ACTION_DIM, Observation

OPEN_GRIPPER = -1.0  # the gripper command of LIBERO's settle steps
HOLD_SOURCE = (-1, -1)


class ExecutionConfigError(ValueError):
    """An execution policy whose parameters do not fit the delay, the horizon or the policy."""


class ExecutionPolicy(ABC):
    """Which action of which chunk runs at each control step, and when to query (module docstring).

    Subclasses set :attr:`name` (the ``--execution`` spelling) and :attr:`params` (key -> default;
    the parser coerces values to the default's type, ``None`` defaults take ints), implement
    :meth:`reset`, :meth:`wants_query`, :meth:`receive` and :meth:`_select`, and may override
    :meth:`_check` (parameter rules), :meth:`_produce` (make the chunk, e.g. guided sampling) and
    :meth:`whole_chunks`.
    """

    name: ClassVar[str] = ""
    params: ClassVar[dict[str, Any]] = {}
    #: True when the scheme needs the policy's velocity function (``FlowPolicy.flow_sampler``).
    needs_velocity: ClassVar[bool] = False
    #: Attributes the scheme needs the policy to have (e.g. a trained prefix policy's ``infer_continuation``,
    #: ``max_delay``, ``past_prefix``), and what kind of policy has them (for the error); when non-empty,
    #: :meth:`bind` then reads what the policy was trained for.
    requires: ClassVar[tuple[str, ...]] = ()
    requires_what: ClassVar[str] = ""
    #: The scheme's rows of the latency study (``wam-eval study latency``): label -> spec template, ``{s}``
    #: the actions run per query. None: one row named after the scheme (``execute={s}`` when it takes
    #: ``execute``); ``{}`` keeps the scheme out of the study (the docstring of its module says why).
    latency_study: ClassVar[dict[str, str] | None] = None

    @classmethod
    def summary(cls) -> str:
        """The first line of the class docstring as plain text (what the ``--execution`` help lists)."""
        first = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        return first.replace("``", "").replace(" (module docstring)", "").rstrip(".")

    @classmethod
    def latency_rows(cls) -> dict[str, str]:
        """:attr:`latency_study`, with its default filled in."""
        if cls.latency_study is not None:
            return dict(cls.latency_study)
        return {cls.name: f"{cls.name}:execute={{s}}" if "execute" in cls.params else cls.name}

    def __init__(self, **kwargs: Any):
        unknown = sorted(set(kwargs) - set(self.params))
        if unknown:
            raise ExecutionConfigError(
                f"{self.name}: unknown key(s) {unknown}; known: {sorted(self.params) or 'none'}"
            )
        self.options: dict[str, Any] = {**self.params}
        for key, value in kwargs.items():
            self.options[key] = self.coerce(key, value)
        self.delay = 0  # the run's fixed delay d (control steps); the expected one when measured
        self.horizon: int | None = None
        self.measured = False
        self._gripper = OPEN_GRIPPER
        self.source: tuple[int, int] = HOLD_SOURCE
        self.last_query_step: int | None = None
        self._replay: deque[np.ndarray] = deque()  # recorded chunks that answer the next queries (replay)
        self._replay_then: Callable[[], None] | None = None
        self._check(None)  # what can be checked with no delay and no horizon (e.g. execute >= 1)

    @classmethod
    def coerce(cls, key: str, value: Any) -> Any:
        """Parse ``value`` (a string from the command line, or already typed) for parameter ``key``."""
        default = cls.params[key]
        if not isinstance(value, str) or isinstance(default, str):
            return value
        kind = int if default is None else type(default)
        try:
            return kind(value)
        except ValueError:
            raise ExecutionConfigError(
                f"{cls.name}: {key}={value!r} is not a valid {kind.__name__}"
            ) from None

    # ------------------------------------------------------------------ validation
    def configure(self, delay: int, horizon: int | None = None, measured: bool = False) -> None:
        """Validate against the delay ``d`` (steps) and the chunk length ``H`` (None: not known yet).

        ``measured``: the delay is measured per call, ``delay`` is then the smallest it can be (1);
        rules that need the exact delay are checked against that and the runtime degrades gracefully
        (a chunk that arrives too late for what is left of the previous one holds, never errors).
        """
        if delay < 0:
            raise ExecutionConfigError(f"{self.name}: delay must be >= 0, got {delay}")
        if horizon is not None:
            if horizon < 1:
                raise ExecutionConfigError(f"{self.name}: horizon must be >= 1, got {horizon}")
            if delay >= horizon:
                raise ExecutionConfigError(
                    f"{self.name}: delay d={delay} >= chunk horizon H={horizon}: a chunk would be used up "
                    "before it arrives (need d < H)"
                )
        self.delay, self.horizon, self.measured = int(delay), horizon, bool(measured)
        self._check(horizon)

    def bind(self, policy) -> None:  # noqa: B027 (optional hook, default: nothing to read)
        """Read what the scheme needs to know about ``policy`` (called before :meth:`configure`)."""

    def _check(self, horizon: int | None) -> None:  # noqa: B027 (optional hook, default: no rules)
        """Parameter rules (``self.delay`` is set); raise :class:`ExecutionConfigError`."""

    def whole_chunks(self) -> bool:
        """True when every chunk runs whole, positions 0..H-1 in order, and the next query follows its
        last action (what a self-feedback model whose fed-back block spans one chunk needs). Only
        meaningful once :meth:`configure` has run with the horizon."""
        return False

    # ------------------------------------------------------------------ the episode protocol
    @abstractmethod
    def reset(self) -> None:
        """Forget every chunk (start of an episode); keeps the configuration."""

    @abstractmethod
    def wants_query(self, step: int) -> bool:
        """Whether to query with the observation of ``step`` (asked only when no query is in flight)."""

    def annotate(self, obs: Observation) -> Observation:
        """Add what the policy needs to know about execution to ``obs.extras`` (default: nothing)."""
        return obs

    def query(self, policy, obs: Observation, step: int, delay: int) -> np.ndarray:
        """Produce the chunk for the observation of ``step``; ``delay`` is the expected delay (steps).

        Default: ``policy.infer(obs)``; chunks queued by :meth:`replay` come first. The runner times this call
        for ``--latency measured``.
        """
        self.last_query_step = step
        if self._replay:
            chunk = self._replay.popleft()
            if not self._replay:
                self._end_replay()
            return chunk
        return self._produce(policy, obs, step, delay)

    def replay(self, chunks, then=None) -> None:
        """Answer the next ``len(chunks)`` queries with ``chunks`` (recorded ``(H, 7)`` arrays, in order)
        instead of producing them, then call ``then()`` (e.g. restore the policy's noise generator) and
        produce again. Kept across :meth:`reset`: a forked rollout (:mod:`eval.forks`) queues the chunks of
        the episode it re-enacts before the runner resets the episode."""
        self._replay = deque(np.asarray(c, np.float32) for c in chunks)
        self._replay_then = then
        if not self._replay:
            self._end_replay()

    def _end_replay(self) -> None:
        then, self._replay_then = self._replay_then, None
        if then is not None:
            then()

    def _produce(self, policy, obs: Observation, step: int, delay: int) -> np.ndarray:
        return policy.infer(obs)

    @abstractmethod
    def receive(self, chunk: np.ndarray, query_step: int, step: int, chunk_id: int) -> None:
        """The chunk queried at ``query_step`` arrives at ``step`` (usable for the action of ``step``)."""

    def action(self, step: int) -> np.ndarray:
        """The ``(7,) float32`` action to execute at ``step``; sets :attr:`source`."""
        picked = self._select(step)
        if picked is None:
            self.source = HOLD_SOURCE
            return self.hold()
        action, chunk_id, index = picked
        action = np.asarray(action, dtype=np.float32)
        self.source = (int(chunk_id), int(index))
        self._gripper = float(action[-1])
        return action

    @abstractmethod
    def _select(self, step: int) -> tuple[np.ndarray, int, int] | None:
        """``(action, chunk_id, index)`` for ``step``, or None to hold."""

    def hold(self) -> np.ndarray:
        """Zero motion, gripper command kept."""
        a = np.zeros(ACTION_DIM, dtype=np.float32)
        a[-1] = self._gripper
        return a

    def _reset_hold(self) -> None:
        """The per-episode part of :meth:`reset` every subclass calls."""
        self._gripper = OPEN_GRIPPER
        self.source = HOLD_SOURCE
        self.last_query_step = None

    # ------------------------------------------------------------------ description
    def describe(self) -> dict:
        """A JSON-able description: name and every parameter (defaults included)."""
        return {"name": self.name, **self.options}

    def spec(self) -> str:
        """The canonical ``--execution`` spelling: non-default parameters, sorted by key."""
        changed = {k: v for k, v in sorted(self.options.items()) if v != self.params[k]}
        return self.name + (":" + ",".join(f"{k}={v}" for k, v in changed.items()) if changed else "")

    def resolved(self) -> str:
        """Every parameter with the value it runs with, defaults included, sorted by key: unlike :meth:`spec`,
        it changes when a default does."""
        return self.name + "".join(
            (":" if i == 0 else ",") + f"{k}={v}" for i, (k, v) in enumerate(sorted(self.options.items()))
        )

    def identity(self) -> str:
        """What a resumed run must match: every parameter's value (:meth:`resolved`), plus the content of any
        file it names (acr's router); a run written with other defaults is another run."""
        return self.resolved()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.spec()}>"


def check_range(who: str, key: str, value: int, lo: int, hi: int | None, why: str = "") -> None:
    """``lo <= value <= hi`` or an :class:`ExecutionConfigError` naming ``key``."""
    if value < lo or (hi is not None and value > hi):
        span = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ExecutionConfigError(f"{who}: {key}={value} outside {span}" + (f" ({why})" if why else ""))


class ChunkTimeline:
    """One chunk laid on the step axis: position ``i`` runs at ``origin + i`` (for ``first <= i < stop``)."""

    __slots__ = ("chunk", "origin", "first", "stop", "chunk_id")

    def __init__(
        self, chunk: np.ndarray, origin: int, chunk_id: int, first: int = 0, stop: int | None = None
    ):
        self.chunk = chunk
        self.origin = origin
        self.chunk_id = chunk_id
        self.first = first
        self.stop = len(chunk) if stop is None else min(stop, len(chunk))

    def index(self, step: int) -> int | None:
        i = step - self.origin
        return i if self.first <= i < self.stop else None

    def pick(self, step: int) -> tuple[np.ndarray, int, int] | None:
        i = self.index(step)
        return None if i is None else (self.chunk[i], self.chunk_id, i)

    def used_up(self, step: int) -> bool:
        return step - self.origin >= self.stop
