"""ACT as a trainer task (``task: act`` in a recipe).

``model``: an :class:`~.config.ActConfig`; ``data``, the held-out episodes and the statistics: those of every
privileged-state type (:mod:`wam.policies.privileged_state_task`). A sample is a frame's observation and the
actions ``a[t - k : t + D + C]`` (past prefix, future prefix, chunk; :attr:`ActConfig.window`), the steps
before the episode being the settle steps' holds the runner commands there. ACTSmooth (D >= 1) also trains on
``D`` lead-in frames before step 0 (the first observation, the demonstration delayed by up to D held steps):
what its bootstrapped first query sees, a future prefix of holds (:mod:`wam.core.execution.prefix_async`).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from wam.policies.act.config import MODEL_TYPE, ActConfig
from wam.policies.privileged_state_task import PrivilegedStateTask


class ActTask(PrivilegedStateTask):
    name = MODEL_TYPE
    ModelConfig = ActConfig

    def sample_options(self) -> dict[str, Any]:
        c = self.model_config()
        return {"window": c.window, "settle": True, "lead_in": c.max_delay}

    def build_model(self) -> nn.Module:
        from wam.policies.act.model import ActModel

        return ActModel(self.model_config())
