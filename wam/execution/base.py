"""The :class:`ExecutionPolicy` interface and the synchronous scheme :class:`Sync`."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from wam.policy import ACTION_DIM, Observation


class ExecutionPolicy(ABC):
    """Decides, per control step, whether to query the policy and which action to execute.

    Chunks are ``(H, 7) float32`` arrays of unnormalised actions; steps are control-step indices
    within the episode (settle steps excluded), starting at 0.
    """

    @abstractmethod
    def reset(self) -> None:
        """Forget all chunks (start of an episode)."""

    @abstractmethod
    def wants_query(self, step: int) -> bool:
        """Whether the policy should be queried with the observation of ``step``."""

    def annotate(self, obs: Observation) -> Observation:
        """Add what the policy needs to know about execution to ``obs.extras`` (default: nothing)."""
        return obs

    @abstractmethod
    def add_chunk(self, chunk: np.ndarray, step: int) -> None:
        """Receive the chunk queried with the observation of ``step``."""

    @abstractmethod
    def action(self, step: int) -> np.ndarray:
        """The ``(7,)`` action to execute at ``step``."""

    def describe(self) -> dict:
        """A JSON-able description (recorded in metrics.json; a resumed run must match it)."""
        return {"name": type(self).__name__}


class Sync(ExecutionPolicy):
    """Query, execute the first ``n_execute`` actions of the chunk, query again (no latency).

    ``n_execute=None`` executes the whole chunk. A chunk shorter than ``n_execute`` is executed
    whole before the next query.
    """

    def __init__(self, n_execute: int | None = None):
        if n_execute is not None and n_execute < 1:
            raise ValueError(f"Sync: n_execute must be >= 1 or None, got {n_execute}")
        self.n_execute = n_execute
        self.reset()

    def reset(self) -> None:
        self._chunk: np.ndarray | None = None
        self._start = 0  # step at which the current chunk was queried
        self._length = 0  # how many of its actions run

    def wants_query(self, step: int) -> bool:
        return self._chunk is None or step - self._start >= self._length

    def add_chunk(self, chunk: np.ndarray, step: int) -> None:
        chunk = np.asarray(chunk)
        if chunk.ndim != 2 or chunk.shape[0] < 1 or chunk.shape[1] != ACTION_DIM:
            raise ValueError(f"Sync: chunk must have shape (H >= 1, {ACTION_DIM}), got {chunk.shape}")
        self._chunk, self._start = chunk, step
        self._length = len(chunk) if self.n_execute is None else min(self.n_execute, len(chunk))

    def action(self, step: int) -> np.ndarray:
        if self._chunk is None:
            raise RuntimeError("Sync.action called before any chunk was added")
        i = step - self._start
        if not 0 <= i < self._length:
            raise RuntimeError(
                f"Sync.action: step {step} is outside the current chunk (queried at {self._start})"
            )
        return self._chunk[i]

    def describe(self) -> dict:
        return {"name": "Sync", "n_execute": self.n_execute}


def make_execution(spec: str) -> ExecutionPolicy:
    """Build an execution policy from a CLI spec: ``sync`` or ``sync:N`` (execute N actions per chunk)."""
    name, _, arg = spec.partition(":")
    if name.lower() == "sync":
        try:
            return Sync(int(arg) if arg else None)
        except ValueError as e:
            raise ValueError(f"bad execution spec {spec!r}: {e}") from None
    raise ValueError(f"unknown execution policy {spec!r}; known: sync, sync:N")
