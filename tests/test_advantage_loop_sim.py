"""The advantage experiment end to end (``benchmarks/advantage_loop.py``) at the smallest scale: clean and
failure-injected demonstrations, four arms trained through ``wam-train`` (the clean part, the plain mixture,
the indicator as an input, the negative frames weighted 0), validated on sampled scenes with retries and
completion time; a rerun resumes without redoing anything."""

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


def test_every_arm_trains_on_its_data_and_reports_retries(tmp_path):
    cmd = [sys.executable, str(ROOT / "benchmarks" / "advantage_loop.py"), "libero_spatial", "--tasks", "0",
           "--seeds", "0", "--demos", "1", "--injected", "1", "--val-trials", "1", "--root", str(tmp_path),
           "--workers", "1", *TINY]
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert first.returncode == 0, first.stderr[-2000:]
    root = tmp_path / "libero_spatial" / "loop"
    summary = json.loads((root / "summary.json").read_text())
    assert set(summary["table"]) == {"clean", "plain", "conditioned", "filtered"}
    assert summary["table"]["clean"]["episodes"] == 1 and summary["table"]["plain"]["episodes"] == 3
    for arm in summary["table"]:
        assert summary["validate"][f"{arm}/seed0"]["retries"] is not None  # error-free episodes ran
    ckpt = {arm: Path(summary["train"][f"{arm}/seed0"]["checkpoint"]) for arm in summary["table"]}
    recipes = {arm: json.loads((ckpt[arm] / "config.json").read_text()) for arm in ckpt}
    assert recipes["conditioned"]["model"]["advantage_condition"] is True
    assert recipes["filtered"]["model"]["advantage_weight_negative"] == 0
    assert recipes["plain"]["model"]["advantage_condition"] is False
    assert recipes["plain"]["data"]["advantage_key"] is None
    prov = json.loads((ckpt["plain"] / "provenance.json").read_text())
    assert [Path(p["path"]).name for p in prov["mixture"]] == ["clean", "injected"]
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert again.returncode == 0
    assert json.loads((root / "summary.json").read_text())["train"] == summary["train"]  # nothing redone
