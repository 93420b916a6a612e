"""Legato-style continuation at inference: retain the previous chunk's overlap through the start of denoising.

``legato[:execute=s,ramp=r]`` for a flow policy trained with committed prefixes and ramps
(``infer_prefixed(obs, committed, known, ramp)``, ``trained_max_delay`` D and ``trained_max_ramp`` R: a state
flow policy with ``rtc_max_delay`` and ``rtc_max_ramp``; the schedule is :mod:`wam.core.training_time_rtc`'s).
Timeline: that of :class:`~wam.core.execution.rtc_trained.RTCTrained` (``naive_async``'s; the ``d`` actions
that run while the query is in flight are the committed prefix). What changes: the ``r`` action tokens after
the prefix start denoising from a mixture of the previous chunk's plan for those steps and noise, weighted
``1 - k / (r + 1)`` for ramp token ``k`` ([LIBERO-LQ]'s RETAIN as a trained schedule), so the new chunk joins
the old one softly where it overlaps and is free after it. ``ramp=0`` releases the overlap (RELEASE): it is
``rtc_trained`` exactly. The ramp is cut to the tokens the previous chunk still covers.

Valid (named :class:`~wam.core.execution.base.ExecutionConfigError`): ``rtc_trained``'s rules and
``0 <= ramp <= R``.

Each query that continues a running chunk is a replanning boundary (:mod:`wam.core.execution.routing`): a
``decider`` may RELEASE the overlap there (``r = 0`` for that query, [LIBERO-LQ] Section 4.1); RETAIN keeps
the configured ramp. With a decider the observation is encoded once per query (the policy's
``flow_sampler``), for the decider's features and the sampling alike: the policy's ``infer_prefixed`` then
takes that encoding as ``sampler=``.
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ExecutionConfigError
from wam.core.execution.routing import Boundary, RoutedContinuation, pooled_features
from wam.core.execution.rtc_trained import RTCTrained


class Legato(RoutedContinuation, RTCTrained):
    """Training-time RTC whose next tokens start from the previous chunk's plan (module docstring)."""

    name = "legato"
    params = {"execute": None, "ramp": 2}
    requires = ("infer_prefixed", "trained_max_delay", "trained_max_ramp")
    requires_what = "a state flow policy trained with model.rtc_max_delay and model.rtc_max_ramp > 0"
    #: the overlap retained (r = 2 tokens) and released (r = 0), as [LIBERO-LQ]'s RETAIN / RELEASE
    latency_study = {"legato": "legato:execute={s},ramp=2", "legato_release": "legato:execute={s},ramp=0"}

    def bind(self, policy) -> None:
        super().bind(policy)
        self.max_ramp = int(policy.trained_max_ramp)

    def _check(self, horizon: int | None) -> None:
        ramp = int(self.options["ramp"])
        if ramp < 0:
            raise ExecutionConfigError(f"{self.name}: ramp={ramp} must be >= 0 (action tokens)")
        super()._check(horizon)
        if hasattr(self, "max_ramp") and ramp > self.max_ramp:
            raise ExecutionConfigError(
                f"{self.name}: ramp={ramp} tokens is beyond the trained max ramp R={self.max_ramp}"
            )

    def fixed_release(self) -> bool:
        return int(self.options["ramp"]) == 0

    def _produce(self, policy, obs, step: int, delay: int) -> np.ndarray:
        cur = self._current
        offset = None if cur is None else step - cur.origin
        if cur is None or offset >= len(cur.chunk):
            return policy.infer_prefixed(obs, np.zeros((0, 7), np.float32))
        d = min(max(int(delay), 0), self.max_delay, len(cur.chunk) - offset)
        committed, known = cur.chunk[offset : offset + d], cur.chunk[offset + d :]
        extra = {}
        if self.decider is not None:  # the decider reads the encoding: make it once, sample from it too
            extra["sampler"] = policy.flow_sampler(obs)
        horizon = int(self.horizon or len(cur.chunk))
        features = pooled_features(extra.get("sampler"))
        release = self.route(Boundary(step, cur.chunk[offset:], horizon, features))
        ramp = 0 if release else int(self.options["ramp"])
        return policy.infer_prefixed(obs, committed, known, ramp, **extra)
