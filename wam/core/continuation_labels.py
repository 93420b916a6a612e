"""The continuation router's label set ([LIBERO-LQ] ACR): a folder per base checkpoint, scheme and delay.

One shard per episode. Layout::

    LABELS/labels.json                       what every shard was made with (below) and the scenes used
    LABELS/shards/<suite>_taskNN_trialNNNN.safetensors

``labels.json``: ``format``, ``fingerprint`` (the base checkpoint's
:func:`~wam.core.checkpoint_folder.model_fingerprint`), ``execution`` (the scheme's canonical spec, RETAIN's
setting), ``delay`` d (control steps), ``horizon`` (steps each fork runs after its boundary),
``forks_per_episode``, ``behaviour`` (the decision at every other boundary), ``criterion``, ``seed``,
``success_hold``, ``max_steps`` (an episode cap below the suite's, null: none), ``jerk_margin``,
``feature_dim`` D_z, ``chunk_horizon`` H, and ``scenes`` (:class:`wam.core.scene_provenance.Scenes` of the
episodes written so far).

A shard holds ``K`` boundaries of one episode (``K`` may be 0): ``features (K, D_z)``, ``reference (K, H, 7)``
(the previous chunk's tail, raw actions, zero-padded), ``mask (K, H)``, ``label (K,)`` (1 = RELEASE won),
``step (K,)``, and the two forks' ``retain_progress``, ``release_progress``, ``retain_jerk``,
``release_jerk`` ``(K,)``. Every file is written atomically; a folder made with other settings is refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wam.core.fileio import atomic_write, write_json_atomic

LABELS_JSON = "labels.json"
SHARDS = "shards"
FORMAT = 1
ARRAYS = (
    "features", "reference", "mask", "label", "step",
    "retain_progress", "release_progress", "retain_jerk", "release_jerk",
)
#: settings that make a label set what it is (a resumed collection must match them all)
IDENTITY = ("format", "fingerprint", "execution", "delay", "horizon", "forks_per_episode", "behaviour",
            "criterion", "seed", "success_hold", "max_steps", "jerk_margin")


#: settings added after the first label sets, and what a folder without them meant
LEGACY_DEFAULTS = {"max_steps": None, "jerk_margin": 0.0}


class LabelSetError(ValueError):
    """A label folder that is missing, malformed or was made with other settings."""


def shard_name(suite: str, task_id: int, trial: int) -> str:
    return f"{suite}_task{task_id:02d}_trial{trial:04d}.safetensors"


def shard_episode(name: str) -> tuple[str, int, int]:
    """``(suite, task_id, trial)`` of a :func:`shard_name`."""
    suite, task, trial = name.removesuffix(".safetensors").rsplit("_", 2)
    return suite, int(task.removeprefix("task")), int(trial.removeprefix("trial"))


def read_meta(folder: str | Path) -> dict:
    path = Path(folder) / LABELS_JSON
    if not path.is_file():
        raise LabelSetError(f"{path}: no label set here (write one with wam-eval router-labels)")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise LabelSetError(f"{path}: not JSON ({e})") from e
    meta = {**LEGACY_DEFAULTS, **meta}
    missing = [k for k in (*IDENTITY, "feature_dim", "chunk_horizon", "scenes") if k not in meta]
    if missing:
        raise LabelSetError(f"{path}: missing {missing}")
    if meta["format"] != FORMAT:
        raise LabelSetError(f"{path}: format {meta['format']!r}, this code reads {FORMAT}")
    return meta


def open_for_writing(folder: str | Path, meta: dict) -> dict:
    """Create the label folder with ``meta``, or check that an existing one was made with the same settings;
    returns the meta on disk (its ``scenes`` so far)."""
    folder = Path(folder)
    meta = {**LEGACY_DEFAULTS, **meta}
    if (folder / LABELS_JSON).exists():
        old = read_meta(folder)
        diff = {k: (old[k], meta[k]) for k in IDENTITY if old[k] != meta[k]}
        if diff:
            raise LabelSetError(
                f"{folder / LABELS_JSON}: made with other settings {diff} (on disk, asked); use another --out"
            )
        return old
    (folder / SHARDS).mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / LABELS_JSON, meta)
    return meta


def write_shard(folder: str | Path, name: str, arrays: dict[str, np.ndarray]) -> Path:
    from safetensors.numpy import save_file

    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise LabelSetError(f"shard {name}: missing arrays {missing}")
    path = Path(folder) / SHARDS / name
    tensors = {k: np.ascontiguousarray(arrays[k]) for k in ARRAYS}
    return atomic_write(path, lambda tmp: save_file(tensors, str(tmp)))


@dataclass
class LabelSet:
    """Every shard of a folder concatenated: ``arrays[name]`` with one row per boundary, ``episode (N,)`` the
    index of each row's shard in ``shards`` (sorted names), and the folder's meta."""

    meta: dict
    shards: list[str]
    episode: np.ndarray
    arrays: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.episode)


def load_label_set(folder: str | Path) -> LabelSet:
    from safetensors.numpy import load_file

    folder = Path(folder)
    meta = read_meta(folder)
    names = sorted(p.name for p in (folder / SHARDS).glob("*.safetensors"))
    if not names:
        raise LabelSetError(f"{folder / SHARDS}: no shards")
    parts, episode = {k: [] for k in ARRAYS}, []
    dz, h = int(meta["feature_dim"]), int(meta["chunk_horizon"])
    for i, name in enumerate(names):
        blob = load_file(str(folder / SHARDS / name))
        missing = [k for k in ARRAYS if k not in blob]
        if missing:
            raise LabelSetError(f"{folder / SHARDS / name}: missing arrays {missing}")
        k = len(blob["label"])
        if blob["features"].shape != (k, dz) or blob["reference"].shape != (k, h, 7):
            raise LabelSetError(
                f"{folder / SHARDS / name}: features {blob['features'].shape} / reference "
                f"{blob['reference'].shape}, expected ({k}, {dz}) / ({k}, {h}, 7) from {LABELS_JSON}"
            )
        for key in ARRAYS:
            parts[key].append(blob[key])
        episode.append(np.full(k, i, np.int64))
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    return LabelSet(meta, names, np.concatenate(episode), arrays)
