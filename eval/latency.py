"""Inference latency and observation staleness in simulated time ([LIBERO-LQ] Section 3.1, Appendix A.1).

:class:`Latency` says how many control steps a query takes: a fixed ``d`` (``--delay d``), one derived
from a latency in milliseconds, ``d = ceil(L / dt_c)`` with ``dt_c = 50 ms`` at LIBERO's 20 Hz
(``--latency-ms L``), or the real wall-clock time of each call, measured with a monotonic clock and
converted the same way per call (``--latency measured``; episodes are then not reproducible, and any
call, however fast, costs at least one step).

:class:`LatencyLoop` is the part of the episode loop that decides what the policy sees and when its
chunks land; ``eval.episode.run_episode`` calls :meth:`LatencyLoop.step` once per control step and
executes the action it returns. Per step ``t``:

1. a chunk in flight whose delay has elapsed is handed to the execution policy (it may run at ``t``);
2. if nothing is in flight and the execution policy wants a chunk, the policy is queried (through
   :meth:`wam.core.execution.ExecutionPolicy.query`, timed) with the observation of step ``t``: the current
   proprioceptive ``state`` but, under staleness ``S`` (``--staleness S``, [Staleness]), the camera images
   **and** the privileged ``environment_state`` of step ``max(t - S, 0)`` (a privileged policy's perception
   is its environment state, so that is its stale part; before the episode start the first frame repeats);
   the chunk lands at ``t + d`` (at ``t`` itself when ``d = 0``);
3. the execution policy picks the action of step ``t`` (the simulator keeps stepping while a query is
   in flight: hold, or the previous chunk, as the execution policy chooses).

The expected delay handed to the execution policy before a query (real-time chunking freezes that many
actions) is ``d`` when fixed; when measured it is the previous call's measured delay (0 before the
first call of an episode, which has nothing to continue anyway).

The first chunk of every episode is validated again against the execution policy with its real length
(:func:`wam.core.execution.check_execution`); a violation raises
:class:`~wam.core.execution.ExecutionConfigError` out of the episode (it is the run's configuration that is
wrong, not this episode).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wam.core.execution import ExecutionPolicy, check_execution
from wam.core.policy_interface import ACTION_DIM, Observation

CONTROL_DT_S = 0.05  # LIBERO's control period (20 Hz)
LATENCY_MODES = ("fixed", "measured")
ACTION_TOL = 1e-6  # how far past [-1, 1] an action may be before it counts as out of range


class PolicyOutputError(ValueError):
    """A policy returned a chunk the runner cannot execute."""


def check_chunk(chunk, step: int) -> np.ndarray:
    """Validate a policy's output at ``step``: ``(H >= 1, 7)`` finite float in [-1, 1]."""
    try:
        arr = np.asarray(chunk, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise PolicyOutputError(
            f"step {step}: policy returned {type(chunk).__name__}, not an array: {e}"
        ) from None
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != ACTION_DIM:
        raise PolicyOutputError(
            f"step {step}: policy returned shape {tuple(arr.shape)}, expected (H, {ACTION_DIM})"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = sorted(set(np.nonzero(bad)[0].tolist()))
        raise PolicyOutputError(f"step {step}: policy returned NaN/inf in chunk rows {rows[:8]}")
    peak = float(np.abs(arr).max())
    if peak > 1.0 + ACTION_TOL:
        r, c = np.unravel_index(int(np.abs(arr).argmax()), arr.shape)
        raise PolicyOutputError(
            f"step {step}: policy action out of range [-1, 1]: chunk[{r}, {c}] = {float(arr[r, c]):.4g}"
        )
    return arr


def steps_for_ms(latency_ms: float) -> int:
    """``ceil(L / 50 ms)``, robust to float rounding (150 ms -> 3, 151 ms -> 4, 0 -> 0)."""
    if not (math.isfinite(latency_ms) and latency_ms >= 0):
        raise ValueError(f"latency_ms must be finite and >= 0, got {latency_ms}")
    return int(math.ceil(round(latency_ms / (CONTROL_DT_S * 1000.0), 9)))


@dataclass(frozen=True)
class Latency:
    """How long a query takes in control steps (module docstring).

    mode: ``fixed`` or ``measured``; delay: ``d`` for ``fixed``; latency_ms: the ``L`` it came from, if any.
    """

    mode: str = "fixed"
    delay: int = 0
    latency_ms: float | None = None

    def __post_init__(self):
        if self.mode not in LATENCY_MODES:
            raise ValueError(f"latency: mode {self.mode!r} is not one of {LATENCY_MODES}")
        if self.delay < 0:
            raise ValueError(f"delay must be >= 0 control steps, got {self.delay}")

    @classmethod
    def from_options(
        cls, delay: int | None = None, latency_ms: float | None = None, latency: str | None = None
    ) -> Latency:
        """From the CLI's mutually exclusive ``--delay`` / ``--latency-ms`` / ``--latency measured``."""
        given = [
            n for n, v in (("--delay", delay), ("--latency-ms", latency_ms), ("--latency", latency)) if v
        ]
        if len(given) > 1:
            raise ValueError(
                f"give at most one of --delay, --latency-ms, --latency; got {' and '.join(given)}"
            )
        if latency not in (None, "", "fixed", "measured"):
            raise ValueError(f"--latency: expected 'measured', got {latency!r}")
        if latency == "measured":
            return cls("measured", 0, None)
        if latency_ms is not None:
            return cls("fixed", steps_for_ms(float(latency_ms)), float(latency_ms))
        return cls("fixed", int(delay or 0), None)

    @property
    def measured(self) -> bool:
        return self.mode == "measured"

    @property
    def planning_delay(self) -> int:
        """The delay execution policies are validated against: ``d``, or 1 (a measured call's least)."""
        return 1 if self.measured else self.delay

    def steps(self, seconds: float) -> int:
        """The delay of one call that took ``seconds`` of wall-clock time."""
        if not self.measured:
            return self.delay
        return max(1, int(math.ceil(round(seconds / CONTROL_DT_S, 9))))

    def describe(self) -> dict:
        return {
            "latency": self.mode,
            "delay": None if self.measured else self.delay,
            "latency_ms": self.latency_ms,
        }


def _perception(obs: Observation) -> tuple[dict, np.ndarray | None]:
    """The stale-able part of an observation (copied: the loop keeps it for S steps)."""
    env_state = None if obs.environment_state is None else np.array(obs.environment_state, copy=True)
    return {k: np.array(v, copy=True) for k, v in obs.images.items()}, env_state


class LatencyLoop:
    """What the policy sees and when its chunks land, for one episode at a time (module docstring).

    execution: the configured execution policy; policy: the policy; latency: :class:`Latency`;
    staleness: ``S`` (control steps); cameras: the cameras the policy asked for (None: all it gets);
    clock: seconds, monotonic (tests pass a fake one).

    After each :meth:`step`: ``queried`` (a query was issued at this step) and ``source``
    (``(chunk_id, index)`` of the executed action, ``(-1, -1)`` for a hold). Per episode:
    ``query_steps`` (the step whose observation each chunk was queried with, in order), ``delays``
    (each chunk's delay in steps), ``infer_s`` (each query's wall-clock seconds) and ``chunks`` (each
    chunk as returned, ``(H, 7) float32``).
    """

    def __init__(
        self,
        execution: ExecutionPolicy,
        policy,
        latency: Latency | None = None,
        staleness: int = 0,
        cameras: tuple[str, ...] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if staleness < 0:
            raise ValueError(f"staleness must be >= 0 control steps, got {staleness}")
        self.execution = execution
        self.policy = policy
        self.latency = latency or Latency()
        self.staleness = int(staleness)
        self.cameras = cameras
        self.clock = clock
        self.reset()

    def reset(self) -> None:
        """Start an episode: nothing in flight, no history, no chunks (the execution policy too)."""
        self.execution.reset()
        self._history: deque = deque(maxlen=self.staleness + 1)
        self._pending: tuple[np.ndarray, int, int, int] | None = None  # chunk, query step, arrival, id
        self._estimate = 0 if self.latency.measured else self.latency.delay
        self.query_steps: list[int] = []
        self.delays: list[int] = []
        self.infer_s: list[float] = []
        self.chunks: list[np.ndarray] = []
        self.queried = False
        self.source: tuple[int, int] = (-1, -1)

    @property
    def in_flight(self) -> bool:
        return self._pending is not None

    def view(self, obs: Observation) -> Observation:
        """The observation the policy gets at this step: its cameras, stale perception, current state."""
        images, env_state = self._history[0] if self.staleness else (obs.images, obs.environment_state)
        if self.cameras is not None:
            images = {c: images[c] for c in self.cameras if c in images}
        # everything else (state, task, step, extras, the environment's object names) is passed on unchanged
        return dataclasses.replace(obs, images=images, environment_state=env_state)

    def step(self, t: int, obs: Observation) -> np.ndarray:
        """The ``(7,) float32`` action of control step ``t`` given its observation ``obs``."""
        if self.staleness:
            self._history.append(_perception(obs))
        if self._pending is not None and self._pending[2] <= t:
            chunk, query_step, _, chunk_id = self._pending
            self._pending = None
            self.execution.receive(chunk, query_step, t, chunk_id)
        self.queried = False
        if self._pending is None and self.execution.wants_query(t):
            self._query(t, obs)
        action = np.asarray(self.execution.action(t), dtype=np.float32)
        self.source = self.execution.source
        return action

    def _query(self, t: int, obs: Observation) -> None:
        view = self.execution.annotate(self.view(obs))
        start = self.clock()
        raw = self.execution.query(self.policy, view, t, self._estimate)
        seconds = self.clock() - start
        chunk = check_chunk(raw, t)
        if not self.query_steps:  # the first chunk of the episode: validate with its real length
            check_execution(
                self.execution,
                self.policy,
                self.latency.planning_delay,
                horizon=len(chunk),
                staleness=self.staleness,
                measured=self.latency.measured,
            )
        d = self.latency.steps(seconds)
        if self.latency.measured:
            self._estimate = d
        chunk_id = len(self.query_steps)
        self.query_steps.append(t)
        self.delays.append(d)
        self.infer_s.append(seconds)
        self.chunks.append(chunk)
        self.queried = True
        if d == 0:
            self.execution.receive(chunk, t, t, chunk_id)
        else:
            self._pending = (chunk, t, t + d, chunk_id)

    def summary(self) -> dict:
        """Per-episode latency figures for metrics.json: delay mean / max (steps), infer p50 / p95 (ms)."""
        if not self.delays:
            return {"delay_mean": None, "delay_max": None, "infer_ms_p50": None, "infer_ms_p95": None}
        ms = 1000.0 * np.asarray(self.infer_s)
        return {
            "delay_mean": float(np.mean(self.delays)),
            "delay_max": int(np.max(self.delays)),
            "infer_ms_p50": float(np.percentile(ms, 50)),
            "infer_ms_p95": float(np.percentile(ms, 95)),
        }
