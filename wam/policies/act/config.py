"""ACT's config: architecture and prefix conditioning (from the recipe), vocabularies (from the data)."""

from __future__ import annotations

from dataclasses import dataclass

from wam.core.policy_interface import ACTION_DIM, MAX_ENV_OBJECTS
from wam.policies.act import POLICY_TYPE
from wam.policies.privileged_state import PrivilegedVocabulary

MODEL_TYPE = POLICY_TYPE.name  # the one home of the name: the registration


@dataclass(frozen=True)
class ActConfig(PrivilegedVocabulary):
    """Architecture of :class:`~.model.ActModel` (the package docstring says what each part is).

    chunk: C, actions per chunk; dim / heads: transformer width and heads; encoder_layers / decoder_layers:
    depths; mlp_ratio: feed-forward width / dim; dropout; max_words: instruction words kept.
    use_vae: the CVAE latent ([ACT]; its encoder of ``vae_layers`` reads the robot and the target chunk in
    training; inference uses z = 0); latent_dim; kl_weight: weight of the KL term.
    past_prefix: k, commanded actions before the observation read as inputs; max_delay: D, the largest
    future prefix trained (0: vanilla ACT, no prefix); relative_actions: actions relative to the anchor
    ``a_t`` (needs D >= 1); goal_progress: one more token, each goal conjunct's progress (as in the flow
    policy).
    objects / words / tasks: filled from the training data (``with_vocabulary``).
    """

    chunk: int = 16
    dim: int = 128
    heads: int = 4
    encoder_layers: int = 2
    decoder_layers: int = 2
    mlp_ratio: int = 4
    dropout: float = 0.0
    max_words: int = 24
    use_vae: bool = False
    latent_dim: int = 32
    vae_layers: int = 2
    kl_weight: float = 10.0
    past_prefix: int = 0
    max_delay: int = 0
    relative_actions: bool = False
    goal_progress: bool = False
    objects: tuple[str, ...] = ()
    words: tuple[str, ...] = ()
    tasks: tuple[tuple[str, int, str], ...] = ()

    def __post_init__(self) -> None:
        self._check_vocabulary()
        positive = ("chunk", "dim", "heads", "decoder_layers", "mlp_ratio", "max_words", "latent_dim")
        bad = [k for k in positive if int(getattr(self, k)) < 1]
        counts = ("encoder_layers", "vae_layers", "past_prefix", "max_delay")
        bad += [k for k in counts if getattr(self, k) < 0]
        if bad:
            raise ValueError(f"{', '.join(bad)} out of range (sizes >= 1; {', '.join(counts)} >= 0)")
        if self.dim % self.heads:
            raise ValueError(f"dim={self.dim} must be a multiple of heads={self.heads}")
        if self.max_delay >= self.chunk:
            raise ValueError(
                f"max_delay D={self.max_delay} >= chunk C={self.chunk}: the future prefix comes from the "
                "chunk being executed, so D < C"
            )
        if self.relative_actions and self.max_delay < 1:
            raise ValueError(
                "relative_actions needs max_delay >= 1: the anchor is the first committed action a_t"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout={self.dropout} must lie in [0, 1)")
        if self.kl_weight < 0:
            raise ValueError(f"kl_weight={self.kl_weight} must be >= 0")

    @property
    def horizon(self) -> int:
        """The chunk length the policy returns (C)."""
        return self.chunk

    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    @property
    def max_objects(self) -> int:
        return MAX_ENV_OBJECTS

    @property
    def window(self) -> tuple[int, int]:
        """The action steps of a training sample relative to its frame: ``(-k, D + C)``."""
        return -self.past_prefix, self.max_delay + self.chunk
