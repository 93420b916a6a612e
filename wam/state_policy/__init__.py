"""A fast chunked flow-matching policy on privileged state (robot state + scene object poses + instruction).

The CPU-scale research policy of the project: a small transformer encodes the instruction, the robot state
and the scene's objects (a set of tokens with a mask: objects differ from task to task), and a small
transformer action expert turns noise into an H-step action chunk by flow matching in the project's one
time convention (tau = 0 noise, 1 data, :mod:`wam.flow_matching`). It exposes its velocity function
(:class:`wam.policy.FlowPolicy`), so latency-aware samplers (real-time chunking) can guide it.

* :mod:`~wam.state_policy.config`: the architecture and the vocabularies (``model_config.json``);
* :mod:`~wam.state_policy.features`: observation -> model inputs (numpy, shared by training and inference);
* :mod:`~wam.state_policy.model`: :class:`StateFlowModel`, its loss and its velocity;
* :mod:`~wam.state_policy.data`: per-frame ``(observation, action chunk)`` samples of a LeRobot dataset;
* :mod:`~wam.state_policy.task`: the trainer task (``task: state_policy`` in a recipe);
* :mod:`~wam.state_policy.policy`: :class:`StateFlowPolicy` for ``wam-eval --policy CHECKPOINT``.
"""

from wam.state_policy.config import MODEL_TYPE, StatePolicyConfig

__all__ = ["MODEL_TYPE", "StatePolicyConfig"]
