"""Turn a dataset into a new, augmented dataset episode by episode (resumable).

Each source episode is loaded whole, transformed (:func:`data.mirror.mirror_episode`,
:func:`data.timescale.timescale_episode`, or both in that order) and written to the output with
``source_episode`` recorded in its ``meta/episodes`` row. Rerunning the same command continues
after the last source episode already in the output. With ``skip_bad`` unreadable source episodes
are skipped and listed in ``OUT/augment_report.json``.
"""

from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from data.features import FeatureNames
from data.mirror import LIBERO, MirrorSpec, mirror_episode
from data.reader import LeRobotDataset
from data.timescale import timescale_episode
from data.writer import DatasetWriter
from wam.core.fileio import write_json_atomic

log = logging.getLogger(__name__)


def augment_dataset(
    src: str | Path,
    out: str | Path,
    *,
    mirror: bool = False,
    time_scale: int = 1,
    uniform: bool = False,
    spec: MirrorSpec = LIBERO,
    skip_bad: bool = False,
    names: FeatureNames | None = None,
    publish_every: int = 16,
    progress: bool = True,
) -> dict:
    """Write the augmented copy of ``src`` to ``out``; returns the report (also saved as JSON)."""
    if not mirror and time_scale == 1:
        raise ValueError("nothing to do: pass mirror=True and/or time_scale > 1")
    ds = LeRobotDataset(src, names, skip_bad=skip_bad)
    out = Path(out)
    report: dict = {
        "source": str(src),
        "mirror": mirror,
        "time_scale": time_scale,
        "skipped": [asdict(b) for b in ds.bad],
        "episodes": [],
        "clipped_steps": 0,
    }
    with DatasetWriter(out, ds.schema, publish_every=publish_every) as w:
        done = {int(r["source_episode"]) for r in w.staged_meta() if r.get("source_episode") is not None}
        todo = [e for e in ds.episode_ids if e not in done]
        for e in tqdm(todo, desc=f"augment {Path(src).name}", disable=not progress):
            ep = ds.load_episode(e)
            if mirror:
                ep = mirror_episode(ep, spec)
            if time_scale > 1:
                ep, rep = timescale_episode(ep, time_scale, spec.action_key, partial=not uniform)
                report["clipped_steps"] += rep.clipped_steps
            ep.meta["source_episode"] = e
            report["episodes"].append({"source": e, "output": w.add(ep), "length": ep.length})
    write_json_atomic(out / "augment_report.json", report)
    return report
