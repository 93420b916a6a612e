"""The privileged-state flow policy's config: architecture (from the recipe), vocabularies (from data).

A recipe's ``model`` section sets the architecture fields; ``with_vocabulary``
(:class:`~wam.policies.privileged_state.PrivilegedVocabulary`) fills in
what the training data decides — the scene object names, the instruction words and the tasks trained on — so
that one ``model_config.json`` says everything a checkpoint can be run on. Bad input at inference (an object,
an instruction or a suite the checkpoint never saw) is a named error, not a silent guess.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from wam.core.policy_interface import ACTION_DIM, MAX_ENV_OBJECTS
from wam.policies.privileged_state import PrivilegedVocabulary
from wam.policies.state_flow_policy import POLICY_TYPE

MODEL_TYPE = POLICY_TYPE.name  # the one home of the name: the registration


@dataclass(frozen=True)
class StateFlowConfig(PrivilegedVocabulary):
    """Architecture and vocabularies of :class:`~.model.StateFlowModel`.

    horizon: H, actions per chunk; action_patch: actions per action-expert token (H must divide by it);
    dim / heads: transformer width and heads; encoder_layers / expert_layers: depths of the observation
    encoder and the action expert; mlp_ratio: feed-forward width / dim; max_words: instruction words kept;
    time_sampling: training times tau (``uniform``: U[0, 1]; ``beta``: [pi0]'s Beta(1.5, 1) on 1 - tau, more
    samples near noise); flow_samples: (noise, tau) draws per observation in training (the observation is
    encoded once); inference_steps: Euler steps of the sampler; dropout: in the encoder; goal_progress: one
    more observation token, the progress of each goal conjunct (``Observation.goal_progress``; in training,
    the dataset's latched ``stage_max`` over the episode's ``stage_counts``), so a policy of a task of several
    sub-goals reads which are done.
    rtc_max_delay: D of training-time real-time chunking (:mod:`wam.core.training_time_rtc`): each sample's
    first ``d ~ {0 .. D}`` actions are a clean, committed prefix left out of the loss, and the checkpoint can
    continue a committed prefix (``--execution rtc_trained``); 0 (default) trains ordinary flow matching.
    rtc_delay_decay: ``p(d) ∝ exp(-decay d)`` (0: uniform).
    rtc_max_ramp: R, Legato-style continuation on top of training-time RTC (in action tokens): each sample
    also draws a ramp of ``r ~ {0 .. R}`` tokens after its prefix, which starts denoising from a mixture of
    the demonstration and noise (:func:`wam.core.training_time_rtc.start_times`); the checkpoint then also
    runs ``--execution legato``. 0 (default): plain training-time RTC.
    vlash_max_offset: D of VLASH (:mod:`wam.core.osc_rollforward`): the model learns to predict from the robot
    state ``Δ ~ {0 .. D}`` steps ahead (the scene as observed at t, the targets ``a[t + Δ : t + Δ + H]``), its
    robot token isolated (the other observation tokens never read it), ``vlash_offsets`` offsets per sample
    packed into one forward over the shared observation; at inference (``--execution vlash``) the state is
    rolled forward through the committed actions. 0 (default): off.
    advantage_condition / advantage_dropout / advantage_deploy: [Chi0]'s stage-advantage indicator of each
    frame (``data.advantage_key``, written by ``wam-advantage label``) as an input, added to the instruction
    token (:mod:`wam.policies.advantage_conditioning`: dropped to "unknown" with probability
    ``advantage_dropout`` in training, ``advantage_deploy`` in closed loop). advantage_weight_negative: the
    loss weight of samples whose indicator is negative (1, default: no weighting; 0: positive ones only).
    objects / words / tasks: filled from the training data (:meth:`with_vocabulary`): the scene object names,
    the instruction words, and ``[suite, task_id, instruction]`` of every task trained on.
    """

    horizon: int = 16
    action_patch: int = 2
    dim: int = 128
    heads: int = 4
    encoder_layers: int = 2
    expert_layers: int = 3
    mlp_ratio: int = 4
    max_words: int = 24
    time_sampling: Literal["uniform", "beta"] = "uniform"
    flow_samples: int = 1
    inference_steps: int = 10
    dropout: float = 0.0
    goal_progress: bool = False
    rtc_max_delay: int = 0
    rtc_delay_decay: float = 0.0
    rtc_max_ramp: int = 0
    vlash_max_offset: int = 0
    vlash_offsets: int = 2
    advantage_condition: bool = False
    advantage_dropout: float = 0.1
    advantage_deploy: Literal["positive", "negative", "none"] = "positive"
    advantage_weight_negative: float = 1.0
    objects: tuple[str, ...] = ()
    words: tuple[str, ...] = ()
    tasks: tuple[tuple[str, int, str], ...] = ()

    def __post_init__(self) -> None:
        self._check_vocabulary()
        positive = {
            k: getattr(self, k)
            for k in (
                "horizon",
                "action_patch",
                "dim",
                "heads",
                "expert_layers",
                "mlp_ratio",
                "max_words",
                "flow_samples",
                "inference_steps",
            )
        }
        bad = [k for k, v in positive.items() if int(v) < 1]
        if bad:
            raise ValueError(f"{', '.join(bad)} must be >= 1")
        if self.encoder_layers < 0:
            raise ValueError("encoder_layers must be >= 0")
        if self.horizon % self.action_patch:
            raise ValueError(f"horizon={self.horizon} must be a multiple of action_patch={self.action_patch}")
        if self.dim % self.heads:
            raise ValueError(f"dim={self.dim} must be a multiple of heads={self.heads}")
        if not 0 <= self.advantage_dropout <= 1 or not 0 <= self.advantage_weight_negative <= 1:
            raise ValueError(
                f"advantage_dropout={self.advantage_dropout} and advantage_weight_negative="
                f"{self.advantage_weight_negative} must lie in [0, 1]"
            )
        if self.time_sampling not in ("uniform", "beta"):
            raise ValueError(f"time_sampling={self.time_sampling!r}: expected 'uniform' or 'beta'")
        if not 0 <= self.rtc_max_delay < self.horizon:
            raise ValueError(
                f"rtc_max_delay={self.rtc_max_delay} must lie in [0, horizon={self.horizon}): a prefix of D "
                "actions must leave some of the chunk to predict"
            )
        if self.vlash_max_offset < 0 or not 1 <= self.vlash_offsets <= max(self.vlash_max_offset, 1) + 1:
            raise ValueError(
                f"vlash_max_offset={self.vlash_max_offset} must be >= 0 and "
                f"vlash_offsets={self.vlash_offsets} in [1, vlash_max_offset + 1]"
            )
        if self.vlash_max_offset and self.rtc_max_delay:
            raise ValueError(
                "rtc_max_delay and vlash_max_offset cannot both be set: train one scheme per model"
            )
        if self.rtc_max_ramp < 0 or (self.rtc_max_ramp and not self.rtc_max_delay):
            raise ValueError(
                f"rtc_max_ramp={self.rtc_max_ramp} must be >= 0, and a ramp needs rtc_max_delay > 0 (the "
                "Legato-style schedule continues a committed prefix)"
            )
        if not self.rtc_delay_decay >= 0.0:
            raise ValueError(f"rtc_delay_decay={self.rtc_delay_decay} must be >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout={self.dropout} must lie in [0, 1)")

    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    @property
    def max_objects(self) -> int:
        return MAX_ENV_OBJECTS

    @property
    def n_action_tokens(self) -> int:
        return self.horizon // self.action_patch
