"""Feature schema of a LeRobot v3 dataset ([LeRobot]): names, dtypes, shapes, and the roles the loaders need.

A feature is one column of ``meta/info.json["features"]``: ``{"dtype", "shape", "names", "info"?}``.
``dtype`` is a numpy dtype name (``float32``, ``int64``, ``bool``), ``"string"``, or ``"video"``
(stored as MP4, one file per camera holding many episodes). Every frame also carries LeRobot's five
bookkeeping columns (:data:`BOOKKEEPING`).

:class:`FeatureNames` maps the roles the clip and sample loaders need (two camera views, state,
action) onto feature names; the default is LeRobot's LIBERO naming, so a public LIBERO dataset in
LeRobot format is read without renaming. The extra per-frame columns this project writes (episode
success, stage index per goal conjunct, DAgger intervention flag and failure type, advantage labels)
are named by the constants below and declared by the helpers at the bottom: every module takes a
feature name from here, never from a string literal of its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from wam.core.policy_interface import ENV_STATE_FIELDS, MAX_ENV_OBJECTS

AGENTVIEW = "observation.images.image"
WRIST = "observation.images.wrist_image"
STATE = "observation.state"
ACTION = "action"
ENVIRONMENT_STATE = "observation.environment_state"
#: Episode column (``meta/episodes``): the scene's object names, slot by slot of ``ENVIRONMENT_STATE``.
ENVIRONMENT_OBJECTS = "environment_objects"

#: LeRobot's per-frame bookkeeping columns, present in every data parquet.
BOOKKEEPING: dict[str, dict] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}

#: Per-frame columns written by collection / DAgger (:func:`episode_success_feature`, :func:`stage_feature`,
#: :func:`stage_max_feature`, :func:`dagger_features`) and by the stage-advantage labeller
#: (:func:`advantage_feature`).
EPISODE_SUCCESS = "episode_success"
STAGE_INDEX = "stage_index"
STAGE_MAX = "stage_max"
INTERVENTION = "intervention"
FAILURE_TYPE = "failure_type"
ADVANTAGE = "advantage"
ADVANTAGE_VALUE = "advantage_value"

#: Maximum number of goal conjuncts a ``stage_index`` row holds (LIBERO's four suites need <= 3).
MAX_CONJUNCTS = 4
#: Failure types of heuristic DAgger episodes; ``"none"`` marks nominal frames/episodes.
FAILURE_TYPES = ("none", "misaligned_grasp", "partial_drop", "knocked_object")


@dataclass(frozen=True)
class FeatureSpec:
    """One feature: ``shape`` is per frame (``[1]`` for scalars, ``[H, W, 3]`` for video)."""

    name: str
    dtype: str
    shape: tuple[int, ...]
    names: list[str] | None = None
    info: dict | None = None

    @property
    def is_video(self) -> bool:
        return self.dtype == "video"

    @property
    def is_scalar(self) -> bool:
        return tuple(self.shape) == (1,)

    def to_json(self) -> dict:
        out = {"dtype": self.dtype, "shape": list(self.shape), "names": self.names}
        if self.info is not None:
            out["info"] = self.info
        return out

    @classmethod
    def from_json(cls, name: str, obj: Mapping) -> FeatureSpec:
        return cls(name, obj["dtype"], tuple(int(s) for s in obj["shape"]), obj.get("names"), obj.get("info"))

    def check_frames(self, value: np.ndarray, n: int, where: str) -> np.ndarray:
        """Validate an episode column ``(n, *shape)`` (scalars may be ``(n,)``); return it typed."""
        arr = np.asarray(value)
        if self.dtype == "string":
            if arr.shape not in ((n,), (n, 1)):
                raise ValueError(f"{where}: feature {self.name!r} needs {n} strings, got shape {arr.shape}")
            return arr.reshape(n).astype(str)
        want = (n, *self.shape)
        if self.is_scalar and arr.shape == (n,):
            arr = arr.reshape(n, 1)
        if arr.shape != want:
            raise ValueError(f"{where}: feature {self.name!r} has shape {arr.shape}, expected {want}")
        if self.is_video:
            if arr.dtype != np.uint8:
                raise ValueError(f"{where}: video feature {self.name!r} must be uint8, got {arr.dtype}")
            return arr
        arr = arr.astype(self.dtype, copy=False)
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr.reshape(n, -1)).all(1)).ravel()
            raise ValueError(f"{where}: feature {self.name!r} has NaN/inf at frames {bad[:10].tolist()}")
        return arr


@dataclass(frozen=True)
class FeatureNames:
    """Which feature plays which role. ``views`` are ordered left to right in side-by-side clips."""

    views: tuple[str, ...] = (AGENTVIEW, WRIST)
    state: str = STATE
    action: str = ACTION

    @property
    def required(self) -> tuple[str, ...]:
        return (*self.views, self.state, self.action)


DEFAULT_NAMES = FeatureNames()


def video_feature(name: str, height: int, width: int) -> FeatureSpec:
    """An RGB camera stored as MP4 (``info`` is filled from the first encoded file)."""
    return FeatureSpec(name, "video", (height, width, 3), ["height", "width", "channels"])


def libero_features(
    image_size: tuple[int, int] = (256, 256), names: FeatureNames = DEFAULT_NAMES
) -> dict[str, FeatureSpec]:
    """The LIBERO schema: two cameras, 8-D state (eef pos 3, axis-angle 3, fingers 2), 7-D action."""
    h, w = image_size
    feats = {v: video_feature(v, h, w) for v in names.views}
    feats[names.state] = FeatureSpec(
        names.state, "float32", (8,), ["x", "y", "z", "ax", "ay", "az", "finger_left", "finger_right"]
    )
    feats[names.action] = FeatureSpec(
        names.action, "float32", (7,), ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]
    )
    return feats


def episode_success_feature() -> FeatureSpec:
    """Per-frame copy of the episode's success flag (so frame-level loaders can filter on it)."""
    return FeatureSpec(EPISODE_SUCCESS, "bool", (1,))


def stage_feature(max_conjuncts: int = MAX_CONJUNCTS) -> FeatureSpec:
    """Instantaneous stage sigma_j per goal conjunct (``ProgressTracker.update``); -1 = no conjunct."""
    return FeatureSpec(
        STAGE_INDEX, "int64", (max_conjuncts,), [f"conjunct_{j}" for j in range(max_conjuncts)]
    )


def stage_max_feature(max_conjuncts: int = MAX_CONJUNCTS) -> FeatureSpec:
    """Latched stage M_j per goal conjunct (``ProgressTracker.stage_maxima``); -1 = no conjunct."""
    return FeatureSpec(STAGE_MAX, "int64", (max_conjuncts,), [f"conjunct_{j}" for j in range(max_conjuncts)])


def dagger_features() -> dict[str, FeatureSpec]:
    """``intervention``: True on frames where the corrective (oracle) controller acts;
    ``failure_type``: one of :data:`FAILURE_TYPES`, constant over an episode."""
    return {
        INTERVENTION: FeatureSpec(INTERVENTION, "bool", (1,)),
        FAILURE_TYPE: FeatureSpec(FAILURE_TYPE, "string", (1,)),
    }


def environment_state_feature(max_objects: int = MAX_ENV_OBJECTS) -> FeatureSpec:
    """The privileged scene state (LeRobot's ``observation.environment_state``): one flat float32 row a frame.

    The row holds ``max_objects`` slots of :data:`~wam.core.policy_interface.ENV_STATE_FIELDS` each (position
    m, w-first
    quaternion, joint positions; :mod:`eval.environment_state`): slot j is the j-th name of the episode's
    ``environment_objects`` (``meta/episodes``), slots past the scene's objects are zero. Objects differ
    per task, so the names live with the episode, and a policy reads the slots as a set with a mask.
    """
    names = [f"slot_{j}.{f}" for j in range(max_objects) for f in ENV_STATE_FIELDS]
    info = {
        "fields": list(ENV_STATE_FIELDS),
        "max_objects": max_objects,
        "objects": f"meta/episodes column {ENVIRONMENT_OBJECTS!r}: the scene's object names, slot by slot",
    }
    return FeatureSpec(ENVIRONMENT_STATE, "float32", (max_objects * len(ENV_STATE_FIELDS),), names, info)


def pack_environment_state(rows: np.ndarray, max_objects: int = MAX_ENV_OBJECTS) -> np.ndarray:
    """``(..., K, F)`` scene rows -> ``(..., max_objects * F)`` zero-padded slots (the dataset column)."""
    rows = np.asarray(rows, dtype=np.float32)
    k, f = rows.shape[-2:]
    if f != len(ENV_STATE_FIELDS) or k > max_objects:
        raise ValueError(
            f"environment state rows of shape {rows.shape}: expected (..., K <= {max_objects}, "
            f"{len(ENV_STATE_FIELDS)})"
        )
    out = np.zeros((*rows.shape[:-2], max_objects, f), dtype=np.float32)
    out[..., :k, :] = rows
    return out.reshape(*rows.shape[:-2], max_objects * f)


def unpack_environment_state(flat: np.ndarray, n_objects: int) -> np.ndarray:
    """``(..., max_objects * F)`` dataset column -> ``(..., n_objects, F)`` rows of the scene's objects."""
    flat = np.asarray(flat, dtype=np.float32)
    f = len(ENV_STATE_FIELDS)
    if flat.shape[-1] % f or n_objects > flat.shape[-1] // f:
        raise ValueError(
            f"{ENVIRONMENT_STATE}: a row of {flat.shape[-1]} values does not hold {n_objects} objects "
            f"of {f} fields"
        )
    return flat.reshape(*flat.shape[:-1], -1, f)[..., :n_objects, :]


def advantage_feature(name: str = ADVANTAGE) -> FeatureSpec:
    """A per-frame float32 stage-advantage column written by the labeller: ``advantage`` (the indicator
    I in {0, 1}) or ``advantage_value`` (A in [-1, 1])."""
    return FeatureSpec(name, "float32", (1,))


@dataclass
class Schema:
    """The full feature set of a dataset (bookkeeping columns excluded) plus its frame rate."""

    features: dict[str, FeatureSpec]
    fps: int = 20
    robot_type: str | None = "panda"
    extras: dict = field(default_factory=dict)

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.is_video]

    @property
    def column_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if not f.is_video]

    def check_names(self, names: FeatureNames, where: str) -> None:
        missing = [n for n in names.required if n not in self.features]
        if missing:
            raise KeyError(
                f"{where}: unknown feature names {missing}; the dataset has {sorted(self.features)}"
            )
