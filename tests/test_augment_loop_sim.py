"""The augmentation experiment end to end (``benchmarks/augment_loop.py``) at the smallest scale: clean
demonstrations, their mirrored and time-scaled copies, four arms trained through ``wam-train`` on their
mixtures and validated on sampled scenes; a rerun resumes without redoing anything."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]  # ~1 min of simulation and four trainings
ROOT = Path(__file__).resolve().parents[1]
TINY = ["max_steps=20", "save_every=20", "eval_every=0", "model.dim=32", "model.heads=2",
        "model.encoder_layers=1", "model.expert_layers=1", "batch_size=16", "data.val_episodes=0"]


def test_every_augmentation_arm_trains_on_its_mixture(tmp_path):
    cmd = [sys.executable, str(ROOT / "benchmarks" / "augment_loop.py"), "libero_spatial", "--tasks", "0",
           "--demos", "2", "--seeds", "0", "--val-trials", "1", "--root", str(tmp_path), "--workers", "1",
           *TINY]
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert first.returncode == 0, first.stderr[-2000:]
    root = tmp_path / "libero_spatial" / "loop"
    summary = json.loads((root / "summary.json").read_text())
    assert {arm: row["episodes"] for arm, row in summary["table"].items()} == {
        "base": 2, "mirror": 4, "timescale": 4, "both": 6}
    assert summary["data"]["mirror"]["mirror"] and summary["data"]["timescale"]["time_scale"] == 2
    prov = json.loads((Path(summary["train"]["both/seed0"]["checkpoint"]) / "provenance.json").read_text())
    assert [Path(p["path"]).name for p in prov["mixture"]] == ["demos", "mirror", "timescale"]
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert again.returncode == 0
    assert json.loads((root / "summary.json").read_text())["train"] == summary["train"]  # nothing redone
