"""RETAIN or RELEASE at each replanning boundary ([LIBERO-LQ] Section 4): the hook of router and forks.

A *boundary* is a query that continues a chunk still running (not the first query of an episode, not one
whose previous chunk is used up). The previous chunk's tail from the query's step on, ``tail (n, 7)``,
splits as [LIBERO-LQ] Eq. 1-3 write it: its first ``d`` actions are the committed prefix (they run while the
query is in flight and are kept under both decisions), the rest up to ``H - s`` the *editable overlap*.
The decision applies to the overlap only:

* **RETAIN** keeps the soft continuation over it: RTC's configured guidance schedule (``exp``), Legato's
  configured ramp ``r``;
* **RELEASE** drops it: RTC's guidance weights 0 over the overlap (``schedule=zeros``), Legato's ``r = 0``.

:class:`RoutedContinuation` is mixed into the two schemes that expose a continuation strength
(:class:`~wam.core.execution.rtc.RTC`, :class:`~wam.core.execution.legato.Legato`). With no ``decider`` they
run their configured setting at every boundary; a ``decider(boundary) -> bool`` (True = RELEASE) decides
each one: the learned router ([LIBERO-LQ]'s ACR, :mod:`wam.core.execution.acr`) and the forked rollouts that
label its training data (:mod:`eval.forks`, which force one decision at one step). Every decision of the
episode is kept in :attr:`RoutedContinuation.decisions` as ``(step, release)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

RELEASE, RETAIN = True, False


@dataclass
class Boundary:
    """One replanning boundary as a decider sees it.

    step: the control step of the query; tail: ``(n, 7) float32`` raw actions, the previous chunk from this
    step on (committed prefix first); horizon: H of the chunk being sampled; features: a callable returning
    the policy's pooled encoding of this query's observation (``(D_z,) float32``, computed on first use from
    the encoding the query makes anyway, so reading it costs no second encoder pass).
    """

    step: int
    tail: np.ndarray
    horizon: int
    features: Callable[[], np.ndarray] = field(repr=False)

    def reference(self) -> tuple[np.ndarray, np.ndarray]:
        """[LIBERO-LQ]'s ``R_k``: the tail zero-padded (or cut) to ``(H, 7)``, and its ``(H,)`` validity."""
        tail = np.asarray(self.tail, np.float32)[: self.horizon]
        ref = np.zeros((self.horizon, tail.shape[1] if tail.ndim == 2 else 7), np.float32)
        ref[: len(tail)] = tail
        mask = np.zeros(self.horizon, np.float32)
        mask[: len(tail)] = 1.0
        return ref, mask


def pooled_features(sampler) -> Callable[[], np.ndarray]:
    """The lazy ``Boundary.features`` of a flow sampler that offers ``features()`` (a named error when it does
    not: routing needs the policy's encoding)."""

    def read() -> np.ndarray:
        if not callable(getattr(sampler, "features", None)):
            raise TypeError(
                f"{type(sampler).__name__} offers no features(): a routed continuation needs the policy's "
                "pooled observation encoding"
            )
        return np.asarray(sampler.features(), np.float32).reshape(-1)

    return read


class RoutedContinuation:
    """The per-boundary RETAIN / RELEASE decision of a continuation scheme (module docstring)."""

    decider: Callable[[Boundary], bool] | None = None

    def reset(self) -> None:
        """The scheme's reset, then a fresh episode's decisions (mixed in before the scheme's class)."""
        super().reset()  # type: ignore[misc]
        self.decisions: list[tuple[int, bool]] = []

    def route(self, boundary: Boundary) -> bool:
        """True to RELEASE the editable overlap at this boundary, False to RETAIN it (recorded)."""
        release = self.fixed_release() if self.decider is None else bool(self.decider(boundary))
        self.decisions.append((int(boundary.step), release))
        return release

    def fixed_release(self) -> bool:
        """The configured setting: whether the scheme releases the overlap when no decider is set."""
        return False
