"""The privileged-state flow policy's config: architecture (from the recipe), vocabularies (from data).

A recipe's ``model`` section sets the architecture fields; :meth:`StateFlowConfig.with_vocabulary` fills in
what the training data decides — the scene object names, the instruction words and the tasks trained on — so
that one ``model_config.json`` says everything a checkpoint can be run on. Bad input at inference (an object,
an instruction or a suite the checkpoint never saw) is a named error, not a silent guess.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Literal

from wam.core.policy_interface import ACTION_DIM, MAX_ENV_OBJECTS
from wam.policies.state_flow_policy import POLICY_TYPE

MODEL_TYPE = POLICY_TYPE.name  # the one home of the name: the registration
UNKNOWN_WORD = "<unk>"
_WORD = re.compile(r"[a-z0-9]+")


def instruction_words(text: str) -> list[str]:
    """The lower-case alphanumeric words of an instruction (the tokenisation of the word vocabulary)."""
    return _WORD.findall(text.lower())


@dataclass(frozen=True)
class StateFlowConfig:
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
    objects: tuple[str, ...] = ()
    words: tuple[str, ...] = ()
    tasks: tuple[tuple[str, int, str], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", tuple(str(o) for o in self.objects))
        object.__setattr__(self, "words", tuple(str(w) for w in self.words))
        object.__setattr__(self, "tasks", tuple((str(s), int(t), str(i)) for s, t, i in self.tasks))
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
        if self.time_sampling not in ("uniform", "beta"):
            raise ValueError(f"time_sampling={self.time_sampling!r}: expected 'uniform' or 'beta'")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout={self.dropout} must lie in [0, 1)")
        if len(set(self.objects)) != len(self.objects):
            raise ValueError("objects: names must be unique")

    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    @property
    def max_objects(self) -> int:
        return MAX_ENV_OBJECTS

    @property
    def n_action_tokens(self) -> int:
        return self.horizon // self.action_patch

    def with_vocabulary(
        self, objects: list[str], instructions: list[str], tasks: list[tuple[str, int, str]]
    ) -> StateFlowConfig:
        """This config with the training data's vocabularies (sorted, so independent of data order)."""
        words = sorted({w for text in instructions for w in instruction_words(text)})
        return dataclasses.replace(
            self,
            objects=tuple(sorted(set(objects))),
            words=(UNKNOWN_WORD, *words),
            tasks=tuple(sorted(set(tasks))),
        )

    # ------------------------------------------------------------------ lookups with named errors
    def object_ids(self, names: tuple[str, ...] | list[str], where: str = "observation") -> list[int]:
        """Vocabulary ids of scene objects; an object the checkpoint never saw is a ``ValueError``."""
        index = {n: i for i, n in enumerate(self.objects)}
        unknown = [n for n in names if n not in index]
        if unknown:
            raise ValueError(
                f"{where}: scene objects {unknown} differ from the checkpoint's "
                f"(trained on {list(self.objects)})"
            )
        return [index[n] for n in names]

    def word_ids(self, instruction: str) -> list[int]:
        """Word ids of an instruction (unknown words -> ``<unk>``), at most ``max_words``."""
        index = {w: i for i, w in enumerate(self.words)}
        return [index.get(w, 0) for w in instruction_words(instruction)][: self.max_words]

    def check_instruction(self, instruction: str) -> None:
        """``ValueError`` unless the checkpoint was trained on this instruction."""
        known = {t[2] for t in self.tasks}
        if instruction not in known:
            raise ValueError(
                f"instruction {instruction!r} is not one this checkpoint was trained on "
                f"({len(known)} tasks of suites {sorted({t[0] for t in self.tasks})})"
            )
