"""ACT as a trainer task (``task: act`` in a recipe).

``model``: an :class:`~.config.ActConfig`; ``data``, the held-out episodes and the statistics: those of every
privileged-state type (:mod:`wam.policies.privileged_state_task`). A sample is a frame's observation and the
actions ``a[t - k : t + D + C]`` (past prefix, future prefix, chunk; :attr:`ActConfig.window`).
"""

from __future__ import annotations

from torch import nn

from wam.policies.act.config import MODEL_TYPE, ActConfig
from wam.policies.privileged_state_task import PrivilegedStateTask


class ActTask(PrivilegedStateTask):
    name = MODEL_TYPE
    ModelConfig = ActConfig

    def action_window(self) -> tuple[int, int]:
        return self.model_config().window

    def build_model(self) -> nn.Module:
        from wam.policies.act.model import ActModel

        return ActModel(self.model_config())
