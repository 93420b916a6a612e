"""What every policy on the privileged scene state shares: features, vocabularies and observation tokens.

The privileged-state policies (the flow policy :mod:`wam.policies.state_flow_policy`, ACT
:mod:`wam.policies.act`) read the same observation: the instruction, the robot state and the scene's objects
(a set: objects differ from task to task). This module is their one home for

* the features (numpy; one code for training and inference): :class:`Featurizer`;
* the vocabularies a checkpoint carries (object names, instruction words, tasks trained on):
  :class:`PrivilegedVocabulary`, a mixin of the types' configs, with named errors for what a checkpoint
  never saw;
* the observation tokens (torch): :func:`add_observation_embeddings` / :func:`observation_tokens`;
* one observation as a model batch at inference: :class:`ObservationBatcher`.

The dataset side (columns, per-frame samples) is :mod:`wam.policies.privileged_state_data`.

Robot token (11 values): eef position normalised (q01/q99, 3), eef orientation as the first two columns of its
rotation matrix (6: continuous, unlike LIBERO's axis-angle, whose sign flips near a half turn, where the
gripper pointing down lives), finger positions normalised (2).

Object token (15 values per scene object): position relative to the eef in units of :data:`REL_SCALE` (3),
position normalised over the training scenes (3), orientation as two rotation-matrix columns (6), joint
positions normalised over the training scenes (3; drawers, knobs, doors).

Statistics (q01/q99, :mod:`data.normalize`): ``observation.state`` (8), and the derived
:data:`SCENE_POSITION` (3) / :data:`SCENE_JOINTS` (3), computed over the present object rows of the training
data and stored in the checkpoint's ``norm_stats.json`` like every other statistic.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from data.features import ACTION, MAX_CONJUNCTS, STATE
from data.normalize import FeatureStats, normalize
from wam.core.rotation import axis_angle_to_matrix, quat_to_matrix

SCENE_POSITION = "observation.environment_state.position"
SCENE_JOINTS = "observation.environment_state.joints"
STATS_KEYS = (STATE, ACTION, SCENE_POSITION, SCENE_JOINTS)
REL_SCALE = 0.1  # m: object position relative to the eef, per unit of input
ROBOT_FEATURES = 11
OBJECT_FEATURES = 15


def object_rotations(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` w-first quaternions -> ``(..., 3, 3)`` matrices; an all-zero row (an absent object's
    padding) maps to the identity."""
    q = np.asarray(q, dtype=np.float64)
    absent = ~np.any(q != 0.0, axis=-1, keepdims=True)
    return quat_to_matrix(np.where(absent, np.array([1.0, 0.0, 0.0, 0.0]), q))


def rotation_6d(m: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` -> ``(..., 6)``: the first two columns, a continuous rotation representation."""
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


class Featurizer:
    """Turns raw state / scene rows into the model's token inputs (see the module docstring)."""

    def __init__(self, stats: Mapping[str, FeatureStats]):
        missing = [k for k in (STATE, SCENE_POSITION, SCENE_JOINTS) if k not in stats]
        if missing:
            raise KeyError(f"normalisation statistics lack {missing}; have {sorted(stats)}")
        s = stats[STATE]
        self.eef_stats = _slice(s, slice(0, 3))
        self.finger_stats = _slice(s, slice(6, 8))
        self.pos_stats = stats[SCENE_POSITION]
        self.joint_stats = stats[SCENE_JOINTS]

    def robot(self, state: np.ndarray) -> np.ndarray:
        """``(..., 8)`` LIBERO state -> ``(..., 11) float32``."""
        state = np.asarray(state, dtype=np.float64)
        return np.concatenate(
            [
                normalize(state[..., 0:3], self.eef_stats),
                rotation_6d(axis_angle_to_matrix(state[..., 3:6])),
                normalize(state[..., 6:8], self.finger_stats),
            ],
            axis=-1,
        ).astype(np.float32)

    def objects(self, rows: np.ndarray, state: np.ndarray) -> np.ndarray:
        """``(..., K, 10)`` scene rows and ``(..., 8)`` state -> ``(..., K, 15) float32``."""
        rows = np.asarray(rows, dtype=np.float64)
        eef = np.asarray(state, dtype=np.float64)[..., None, 0:3]
        pos = rows[..., 0:3]
        return np.concatenate(
            [
                (pos - eef) / REL_SCALE,
                normalize(pos, self.pos_stats),
                rotation_6d(object_rotations(rows[..., 3:7])),
                normalize(rows[..., 7:10], self.joint_stats),
            ],
            axis=-1,
        ).astype(np.float32)


def _slice(stats: FeatureStats, idx: slice) -> FeatureStats:
    return FeatureStats(
        mean=stats.mean[idx],
        std=stats.std[idx],
        min=stats.min[idx],
        max=stats.max[idx],
        q01=stats.q01[idx],
        q99=stats.q99[idx],
        count=stats.count,
    )


# ---------------------------------------------------------------------------------------------- vocabularies
UNKNOWN_WORD = "<unk>"
_WORD = re.compile(r"[a-z0-9]+")


def instruction_words(text: str) -> list[str]:
    """The lower-case alphanumeric words of an instruction (the tokenisation of the word vocabulary)."""
    return _WORD.findall(text.lower())


class PrivilegedVocabulary:
    """Mixin of a frozen config dataclass with fields ``objects``, ``words``, ``tasks`` and ``max_words``:
    the vocabularies filled from the training data, and lookups with named errors."""

    objects: tuple[str, ...]
    words: tuple[str, ...]
    tasks: tuple[tuple[str, int, str], ...]
    max_words: int

    def _check_vocabulary(self) -> None:
        """Normalise the vocabulary fields to tuples of str (as read from JSON) and refuse duplicate objects;
        the configs' ``__post_init__`` calls it."""
        object.__setattr__(self, "objects", tuple(str(o) for o in self.objects))
        object.__setattr__(self, "words", tuple(str(w) for w in self.words))
        object.__setattr__(self, "tasks", tuple((str(s), int(t), str(i)) for s, t, i in self.tasks))
        if len(set(self.objects)) != len(self.objects):
            raise ValueError("objects: names must be unique")

    def with_vocabulary(self, objects: list[str], instructions: list[str], tasks: list[tuple[str, int, str]]):
        """This config with the training data's vocabularies (sorted, so independent of data order)."""
        words = sorted({w for text in instructions for w in instruction_words(text)})
        return dataclasses.replace(
            self,
            objects=tuple(sorted(set(objects))),
            words=(UNKNOWN_WORD, *words),
            tasks=tuple(sorted(set(tasks))),
        )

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


# ---------------------------------------------------------------------------------------------- tokens
def mlp(dim: int, hidden: int, out: int | None = None) -> nn.Sequential:
    """``Linear -> GELU(tanh) -> Linear``."""
    return nn.Sequential(nn.Linear(dim, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, out or dim))


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, heads: int, mask: torch.Tensor | None):
    """Multi-head SDPA on ``(B, S, D)`` inputs; ``mask`` bool, True = attend: ``(B, Sq, Sk)``, ``(B, 1, Sk)``
    (a key mask) or ``(Sq, Sk)``; None attends everywhere."""
    b, sq, d = q.shape
    q, k, v = (t.reshape(b, -1, heads, d // heads).transpose(1, 2) for t in (q, k, v))
    if mask is not None and mask.ndim == 3:
        mask = mask[:, None]
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    return out.transpose(1, 2).reshape(b, sq, d)


def add_observation_embeddings(
    module: nn.Module, n_words: int, n_objects: int, max_words: int, dim: int, goal_progress: bool = False,
    advantage: tuple[float, str] | None = None,
) -> None:
    """Give ``module`` the embeddings :func:`observation_tokens` reads (attributes ``word_embed``,
    ``word_pos``, ``instruction_proj``, ``robot_proj``, ``object_embed``, ``object_proj``, ``type_embed``,
    with ``goal_progress`` ``goal_proj``, with ``advantage`` (dropout, deploy value) ``advantage``, the
    stage-advantage indicator's :class:`~wam.policies.advantage_conditioning.AdvantageConditioner`):
    attributes of the model itself, so checkpoints keep their keys.
    ``word_pos`` and ``type_embed`` start at zero: the caller draws them (normal, std 0.02) with its other
    parameters, so a seed gives the same model as before the helper existed."""
    module.word_embed = nn.Embedding(n_words, dim)
    module.word_pos = nn.Parameter(torch.zeros(max_words, dim))
    module.instruction_proj = mlp(dim, 2 * dim)
    module.robot_proj = mlp(ROBOT_FEATURES, 2 * dim, dim)
    module.object_embed = nn.Embedding(n_objects, dim)
    module.object_proj = mlp(OBJECT_FEATURES, 2 * dim, dim)
    module.type_embed = nn.Parameter(torch.zeros(3, dim))
    if goal_progress:  # (progress, present) of each of MAX_CONJUNCTS goal conjuncts -> one token
        module.goal_proj = mlp(2 * MAX_CONJUNCTS, 2 * dim, dim)
    if advantage is not None:  # (dropout, deploy): [Chi0]'s indicator, added to the instruction token
        from wam.policies.advantage_conditioning import AdvantageConditioner

        module.advantage = AdvantageConditioner(dim, *advantage)


def observation_tokens(
    module: nn.Module, batch: Mapping[str, torch.Tensor], robot_extra: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The observation tokens ``(B, 2 + K, dim)`` and their mask ``(B, 2 + K) bool`` (True = real).

    One instruction token (word embeddings plus word positions, mean-pooled over the words), one robot token
    (plus ``robot_extra (B, dim)`` when given; the instruction token plus the stage-advantage embedding of
    ``batch["advantage"] (B,)`` with ``advantage``), with ``goal_proj`` one goal-progress token
    (``batch["goal"]``, ``batch["goal_mask"]`` ``(B, MAX_CONJUNCTS)``), then one token per scene object (its
    name embedding plus a projection of its 15 features); absent objects are masked. Batch keys: ``words (B,
    L) int64``, ``word_mask (B, L)``, ``robot (B, 11)``, ``objects (B, K, 15)``, ``object_ids (B, K)``,
    ``object_mask (B, K)``.
    """
    words, word_mask = batch["words"], batch["word_mask"]
    w = module.word_embed(words) + module.word_pos[: words.shape[1]]
    wm = word_mask.to(w.dtype)[..., None]
    pooled = (w * wm).sum(1) / wm.sum(1).clamp(min=1.0)
    instruction = module.instruction_proj(pooled)[:, None] + module.type_embed[0]
    if hasattr(module, "advantage"):  # the frame's indicator in training; the deployment value in closed loop
        adv = module.advantage(batch) if "advantage" in batch else module.advantage.inference(len(pooled))
        instruction = instruction + adv[:, None].to(instruction.dtype)
    robot = module.robot_proj(batch["robot"])
    if robot_extra is not None:
        robot = robot + robot_extra
    robot = robot[:, None] + module.type_embed[1]
    objects = module.object_embed(batch["object_ids"]) + module.object_proj(batch["objects"])
    objects = objects + module.type_embed[2]
    fixed = [instruction, robot]
    if hasattr(module, "goal_proj"):
        goal = torch.cat([batch["goal"], batch["goal_mask"].to(batch["goal"].dtype)], dim=-1)
        fixed.append(module.goal_proj(goal)[:, None])
    tokens = torch.cat([*fixed, objects], dim=1)
    ones = torch.ones(tokens.shape[0], len(fixed), dtype=torch.bool, device=tokens.device)
    return tokens, torch.cat([ones, batch["object_mask"].bool()], dim=1)


# ---------------------------------------------------------------------------------------------- inference
class ObservationBatcher:
    """One :class:`~wam.core.policy_interface.Observation` -> the batch (B = 1) :func:`observation_tokens`
    reads, for a checkpoint's ``config`` (a :class:`PrivilegedVocabulary` with ``goal_progress``) and
    statistics. :meth:`reset` checks the instruction; bad input (an unknown instruction or scene object, an
    observation without ``environment_state``) is a named ``ValueError``."""

    def __init__(self, config, stats: Mapping[str, FeatureStats], who: str):
        missing = [k for k in STATS_KEYS if k not in stats]
        if missing:
            raise KeyError(f"normalisation statistics lack {missing}; have {sorted(stats)}")
        self.config = config
        self.featurizer = Featurizer(stats)
        self.who = who
        self._words: list[int] | None = None
        self._objects: tuple[tuple[str, ...], list[int]] | None = None

    def reset(self, task: str) -> None:
        self.config.check_instruction(task)
        self._words = self.config.word_ids(task)
        self._objects = None

    def _object_ids(self, names: tuple[str, ...]) -> list[int]:
        if self._objects is None or self._objects[0] != names:
            self._objects = (names, self.config.object_ids(list(names), where="scene"))
        return self._objects[1]

    def __call__(self, obs) -> dict[str, torch.Tensor]:
        from wam.policies.privileged_state_data import pad_goal_progress

        if self._words is None:
            raise RuntimeError(f"{self.who}: call reset(task) before infer()")
        if obs.environment_state is None:
            raise ValueError(f"{self.who} needs obs.environment_state (the runner fills it for this policy)")
        rows = np.asarray(obs.environment_state, dtype=np.float32)
        ids = self._object_ids(tuple(obs.environment_objects))
        state = np.asarray(obs.state, dtype=np.float32)
        words = self._words or [0]
        batch = {
            "robot": torch.from_numpy(self.featurizer.robot(state))[None],
            "objects": torch.from_numpy(self.featurizer.objects(rows, state))[None],
            "object_ids": torch.tensor([ids], dtype=torch.int64),
            "object_mask": torch.ones(1, len(ids), dtype=torch.bool),
            "words": torch.tensor([words], dtype=torch.int64),
            "word_mask": torch.tensor([[bool(self._words)] * len(words)]),
        }
        if self.config.goal_progress:
            goal, mask = pad_goal_progress(obs.goal_progress)
            batch["goal"], batch["goal_mask"] = torch.from_numpy(goal)[None], torch.from_numpy(mask)[None]
        return batch
