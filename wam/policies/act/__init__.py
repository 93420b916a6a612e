"""ACT and ACTSmooth on the privileged state: one chunk per forward pass, no denoising ([ACT], [ACTSmooth]).

A transformer encoder reads ``[latent z, state tokens, past prefix, future prefix]`` (the state tokens: the
instruction, the robot and the scene's objects, :mod:`wam.policies.privileged_state`; no camera images) and a
decoder of ``C`` query tokens cross-attends to it and maps each to one action; the loss is L1 on the chunk,
plus ``kl_weight`` times the KL of the optional CVAE latent ([ACT]; off by default, as [ACTSmooth] trains).

``max_delay = 0`` is vanilla ACT: no prefix; the chunk is ``a[t : t + C]``. ``max_delay = D >= 1`` is
ACTSmooth: ``past_prefix = k`` commanded actions before the observation and a future prefix of ``d`` committed
actions ``a[t : t + d]`` (``1 <= d <= D``) are inputs, the chunk is ``a[t + d : t + d + C]``, and all ``D``
delays are trained in one packed forward (:mod:`.model`). ``relative_actions``: every action the model reads
or writes is relative to the anchor ``a_t`` (the first committed action), after normalisation.
Execution: ``--execution prefix_async`` (:mod:`wam.core.execution.prefix_async`) gives the policy the
prefix; ACT runs under every other scheme.

* :mod:`.config`: the architecture and the vocabularies (``model_config.json``);
* :mod:`.model`: :class:`ActModel`, its packed block-sparse attention and its loss;
* :mod:`.policy`: :class:`ActPolicy` for ``wam-eval --policy CHECKPOINT``;
* :mod:`.task`: the trainer task (``task: act`` in a recipe);
* :mod:`.tiny`: a tiny random checkpoint and an observation it accepts (tests).
"""

from wam.core.policy_types import PolicyType

POLICY_TYPE = PolicyType(
    name="act",
    model=f"{__name__}.model:ActModel",
    policy=f"{__name__}.policy:ActPolicy.from_checkpoint",
    task=f"{__name__}.task:ActTask",
    tiny_checkpoint=f"{__name__}.tiny:write_tiny_checkpoint",
)

__all__ = ["POLICY_TYPE"]
