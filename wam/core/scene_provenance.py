"""Which LIBERO scenes a set of episodes started from: the provenance a checkpoint carries and an evaluation
checks against.

A LIBERO episode starts from one of two kinds of scene (:meth:`eval.libero_env.LiberoEnv.reset`):
``fixed`` — LIBERO's init state ``trial`` of the task (0..49, the benchmark's test states, whatever the run
seed) — or ``sampled`` — a scene drawn by the task's own samplers from the episode seed of ``(seed, trial)``.
:class:`Scenes` holds a set of them. A trainer writes the scenes of its training data (train and validation
episodes alike) into every checkpoint as ``provenance.json``; ``wam-eval`` refuses to report a policy on
scenes its own demonstrations came from (:meth:`Scenes.overlap`), unless told it means to.

``provenance.json``::

    {"format": 1, "datasets": ["datasets/state/libero_10"], "episodes": 712,
     "scenes": {"libero_10/0": {"fixed": [], "sampled": {"7": [1000, 1001, ...]}}, ...}}
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT = 1
INIT_MODES = ("fixed", "sampled")


@dataclass
class Scenes:
    """fixed: ``(suite, task_id) -> init-state indices``; sampled: ``(suite, task_id, seed) -> trials``."""

    fixed: dict[tuple[str, int], set[int]] = field(default_factory=dict)
    sampled: dict[tuple[str, int, int], set[int]] = field(default_factory=dict)

    def add(self, suite: str, task_id: int, init: str, trial: int, seed: int) -> None:
        """Record one episode's scene (``seed`` matters for ``sampled`` scenes only)."""
        if init == "fixed":
            self.fixed.setdefault((str(suite), int(task_id)), set()).add(int(trial))
        elif init == "sampled":
            self.sampled.setdefault((str(suite), int(task_id), int(seed)), set()).add(int(trial))
        else:
            raise ValueError(f"scene of {suite} task {task_id} trial {trial}: init {init!r} is not one of "
                             f"{INIT_MODES}")

    def __len__(self) -> int:
        return sum(map(len, self.fixed.values())) + sum(map(len, self.sampled.values()))

    def union(self, other: Scenes) -> Scenes:
        out = Scenes()
        for src in (self, other):
            for key, trials in src.fixed.items():
                out.fixed.setdefault(key, set()).update(trials)
            for key, trials in src.sampled.items():
                out.sampled.setdefault(key, set()).update(trials)
        return out

    def overlap(self, other: Scenes) -> list[tuple[str, int, str, int]]:
        """``(suite, task_id, init, trial)`` of every scene in both (sorted)."""
        out = [(s, t, "fixed", i) for (s, t), trials in self.fixed.items()
               for i in trials & other.fixed.get((s, t), set())]
        out += [(s, t, "sampled", i) for (s, t, seed), trials in self.sampled.items()
                for i in trials & other.sampled.get((s, t, seed), set())]
        return sorted(out)

    def to_json(self) -> dict[str, Any]:
        keys = sorted({k for k in self.fixed} | {(s, t) for s, t, _ in self.sampled})
        out: dict[str, Any] = {}
        for s, t in keys:
            sampled = {str(seed): sorted(trials) for (s2, t2, seed), trials in sorted(self.sampled.items())
                       if (s2, t2) == (s, t)}
            out[f"{s}/{t}"] = {"fixed": sorted(self.fixed.get((s, t), ())), "sampled": sampled}
        return out

    @classmethod
    def from_json(cls, raw: Mapping[str, Any], where: str = "scenes") -> Scenes:
        out = cls()
        try:
            for key, entry in raw.items():
                suite, _, task = key.rpartition("/")
                for trial in entry.get("fixed", ()):
                    out.add(suite, int(task), "fixed", int(trial), 0)
                for seed, trials in entry.get("sampled", {}).items():
                    for trial in trials:
                        out.add(suite, int(task), "sampled", int(trial), int(seed))
        except (AttributeError, TypeError, ValueError) as e:
            raise ValueError(f"{where}: not a scene set ({e})") from e
        return out


def episodes_scenes(rows: Iterable[Mapping[str, Any]]) -> Scenes:
    """The scenes of episode metadata rows (``suite``, ``task_id``, ``trial``, ``init``, ``seed`` each, as
    ``wam-data collect`` writes them); a row without a suite or trial is skipped (not a LIBERO episode)."""
    out = Scenes()
    for row in rows:
        if row.get("suite") is None or row.get("trial") is None or row.get("task_id") is None:
            continue
        out.add(row["suite"], row["task_id"], row.get("init") or "fixed", row["trial"], row.get("seed", 7))
    return out


def provenance_doc(datasets: Iterable[str], episodes: int, scenes: Scenes) -> dict[str, Any]:
    return {"format": FORMAT, "datasets": [str(d) for d in datasets], "episodes": int(episodes),
            "scenes": scenes.to_json()}


def read_provenance(path: str | Path) -> tuple[dict[str, Any], Scenes]:
    """``(document, scenes)`` of a ``provenance.json`` (``ValueError`` naming the file if malformed)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("scenes"), dict):
        raise ValueError(f"{path}: not a provenance file of format {FORMAT}")
    return doc, Scenes.from_json(doc["scenes"], where=str(path))
