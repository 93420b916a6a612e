"""The DAgger loop end to end (``benchmarks/dagger_loop.py``) at the smallest scale: demonstrations, heuristic
and standard recoveries, a held-out recovery split, four arms trained through ``wam-train`` on mixtures and
validated on sampled scenes; a rerun resumes without redoing anything."""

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


def test_one_dagger_loop_trains_every_arm_on_its_mixture(tmp_path):
    cmd = [sys.executable, str(ROOT / "benchmarks" / "dagger_loop.py"), "libero_spatial", "--failures",
           "knocked_object", "--tasks", "0", "--seeds", "0", "--demos", "2", "--recoveries", "1",
           "--held-recoveries", "1", "--val-trials", "1", "--root", str(tmp_path), "--workers", "1", *TINY]
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert first.returncode == 0, first.stderr[-2000:]
    root = tmp_path / "libero_spatial" / "loop"
    summary = json.loads((root / "summary.json").read_text())
    assert set(summary["table"]) == {"base", "clean", "heuristic", "standard"}
    assert summary["table"]["base"]["episodes"] == 2 and summary["table"]["heuristic"]["episodes"] == 3
    ckpt = {arm: Path(summary["train"][f"{arm}/seed0"]["checkpoint"]) for arm in ("standard", "heuristic")}
    prov = json.loads((ckpt["standard"] / "provenance.json").read_text())
    assert [Path(p["path"]).name for p in prov["mixture"]] == ["demos", "standard_data_seed0"]
    recipe = json.loads((ckpt["heuristic"] / "config.json").read_text())
    assert recipe["data"]["recovery_split"] == str(root / "recovery_split")
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert again.returncode == 0
    assert json.loads((root / "summary.json").read_text())["train"] == summary["train"]  # nothing redone
