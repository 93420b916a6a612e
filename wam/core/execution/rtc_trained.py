"""Training-time real-time chunking at inference ([LIBERO-LQ] Table 1's "Training-time RTC").

``rtc_trained[:execute=s]`` for a policy trained to continue a committed prefix (``infer_prefixed(obs,
committed)`` and ``trained_max_delay`` D, e.g. a state flow policy with ``rtc_max_delay``,
:mod:`wam.core.training_time_rtc`). Timeline: that of :class:`~wam.core.execution.naive_async.NaiveAsync` (a
query every ``s`` steps; the new chunk takes over at its arrival position ``d``). What changes is the chunk:
the ``d`` actions of the previous chunk that run while the query is in flight (its positions ``offset ..
offset + d - 1``, ``offset`` = steps from its origin to the query) are handed to the policy, which returns a
chunk whose first ``d`` positions are exactly them and whose rest continues them — no guidance, so no extra
backward passes at inference (the cost [RTC]'s inference-time inpainting pays).

The first chunk of an episode has nothing committed: it is sampled with an empty prefix while the robot
holds, as ``naive_async`` does. Under a measured latency the expected delay is the previous call's; a chunk
that lands later takes over at its real arrival position (positions past the prefix were then predicted
for steps that already ran).

Valid (checked up front, named :class:`~wam.core.execution.base.ExecutionConfigError`): the ``naive_async``
rules (``max(d, 1) <= s <= H - d``); a policy trained for prefixes (D >= 1); a fixed delay ``d <= D`` (a
prefix longer than any the policy saw in training is an error, not an extrapolation).
"""

from __future__ import annotations

import numpy as np

from wam.core.execution.base import ExecutionConfigError
from wam.core.execution.naive_async import NaiveAsync


class RTCTrained(NaiveAsync):
    """The naive-async timeline; the policy continues the committed actions (module docstring)."""

    name = "rtc_trained"
    params = {"execute": None}
    requires = ("infer_prefixed", "trained_max_delay")
    requires_what = "a state flow policy trained with model.rtc_max_delay > 0"
    # latency study row: rtc_trained:execute={s}; a study of a policy not trained for it lists it as left out

    def bind(self, policy) -> None:
        """Read D, the longest prefix the policy was trained with (called before ``configure``)."""
        self.max_delay = int(policy.trained_max_delay)

    def _check(self, horizon: int | None) -> None:
        super()._check(horizon)
        if not hasattr(self, "max_delay"):
            return
        if self.max_delay < 1:
            raise ExecutionConfigError(
                f"{self.name}: the policy was not trained with committed prefixes (rtc_max_delay D=0); use "
                "rtc (inference-time guidance) or naive_async"
            )
        if not self.measured and self.delay > self.max_delay:
            raise ExecutionConfigError(
                f"{self.name}: the delay d={self.delay} is beyond the trained max delay D={self.max_delay}: "
                f"the {self.delay} actions committed while a query is in flight would form a longer prefix "
                "than any the policy saw in training"
            )

    def _produce(self, policy, obs, step: int, delay: int) -> np.ndarray:
        cur = self._current
        offset = None if cur is None else step - cur.origin
        if cur is None or offset >= len(cur.chunk):
            return policy.infer_prefixed(obs, np.zeros((0, cur.chunk.shape[1] if cur else 7), np.float32))
        d = min(max(int(delay), 0), self.max_delay, len(cur.chunk) - offset)
        return policy.infer_prefixed(obs, cur.chunk[offset : offset + d])
