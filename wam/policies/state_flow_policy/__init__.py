"""A fast chunked flow-matching policy on privileged state (robot state + scene object poses + instruction).

The CPU-scale research policy of the project: a small transformer encodes the instruction, the robot state
and the scene's objects (a set of tokens with a mask: objects differ from task to task), and a small
transformer action expert turns noise into an H-step action chunk by flow matching ([FlowMatching]) in the
project's one time convention (tau = 0 noise, 1 data, :mod:`wam.core.flow_matching`; [pi0]'s Beta time
sampling as an option). It exposes its velocity function (:class:`wam.core.policy_interface.FlowPolicy`),
so latency-aware samplers (real-time chunking, [RTC]) can guide it.

* :mod:`.config`: the architecture and the vocabularies (``model_config.json``);
* :mod:`.model`: :class:`StateFlowModel`, its loss and its velocity;
* :mod:`.task`: the trainer task (``task: state_flow_policy`` in a recipe);
* :mod:`.policy`: :class:`StateFlowPolicy` for ``wam-eval --policy CHECKPOINT``;
* :mod:`.tiny`: a tiny random checkpoint and an observation it accepts (tests).

The features, vocabularies, observation tokens, per-frame samples and the data side of the task are those of
every privileged-state type: :mod:`wam.policies.privileged_state`, :mod:`~wam.policies.privileged_state_data`
and :mod:`~wam.policies.privileged_state_task`.
"""

from wam.core.policy_types import PolicyType

POLICY_TYPE = PolicyType(
    name="state_flow_policy",
    model=f"{__name__}.model:StateFlowModel",
    policy=f"{__name__}.policy:StateFlowPolicy.from_checkpoint",
    task=f"{__name__}.task:StateFlowTask",
    tiny_checkpoint=f"{__name__}.tiny:write_tiny_checkpoint",
)

__all__ = ["POLICY_TYPE"]
