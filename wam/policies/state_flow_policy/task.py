"""The privileged-state flow policy as a trainer task (``task: state_flow_policy`` in a recipe).

``model``: a :class:`~.config.StateFlowConfig`; ``data``, the held-out episodes and the statistics: those of
every privileged-state type (:mod:`wam.policies.privileged_state_task`).
"""

from __future__ import annotations

from torch import nn

from wam.policies.privileged_state_task import PrivilegedStateTask
from wam.policies.state_flow_policy.config import MODEL_TYPE, StateFlowConfig


class StateFlowTask(PrivilegedStateTask):
    name = MODEL_TYPE
    ModelConfig = StateFlowConfig

    def sample_options(self) -> dict:
        """The chunk ``a[t : t + H]``; for VLASH (``vlash_max_offset`` D) ``a[t : t + D + H]`` and the robot
        state at ``t .. t + D``."""
        cfg = self.model_config()
        d = int(cfg.vlash_max_offset)
        return {"window": (0, cfg.horizon + d), "robot_ahead": d} if d else {"window": (0, cfg.horizon)}

    def build_model(self) -> nn.Module:
        from wam.policies.state_flow_policy.model import StateFlowModel

        return StateFlowModel(self.model_config())
