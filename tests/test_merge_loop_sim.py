"""The merging experiment end to end (``benchmarks/merge_loop.py``) at the smallest scale: two candidates on
disjoint demonstrations and one model on all of them trained through ``wam-train``, merged by ``wam-merge``
with weights chosen on the recovery split and on the in-domain split, every model validated on sampled
scenes; a rerun resumes without redoing anything."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]  # ~2 min of simulation, three trainings, three merges
ROOT = Path(__file__).resolve().parents[1]
TINY = ["max_steps=20", "save_every=20", "eval_every=0", "model.dim=32", "model.heads=2",
        "model.encoder_layers=1", "model.expert_layers=1", "batch_size=16", "data.val_episodes=0"]


def test_candidates_merges_and_the_all_data_model_are_compared(tmp_path):
    cmd = [sys.executable, str(ROOT / "benchmarks" / "merge_loop.py"), "libero_spatial", "--tasks", "0",
           "--demos", "2", "--parts", "2", "--held-recoveries", "1", "--held-demos", "1", "--methods",
           "average", "greedy", "--val-trials", "1", "--root", str(tmp_path), "--workers", "1", *TINY]
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert first.returncode == 0, first.stderr[-2000:]
    root = tmp_path / "libero_spatial" / "loop"
    summary = json.loads((root / "summary.json").read_text())
    assert set(summary["merge"]) == {"average/recovery_split", "greedy/recovery_split", "greedy/in_domain"}
    assert summary["merge"]["average/recovery_split"]["weights"] == [0.5, 0.5]
    for key in ("greedy/recovery_split", "greedy/in_domain"):
        assert sum(summary["merge"][key]["weights"]) == pytest.approx(1.0)
        assert len(summary["merge"][key]["candidate_losses"]) == 2
    report = json.loads((root / "merged" / "greedy_in_domain" / "merge_report.json").read_text())
    assert Path(report["validation"]["data"]).name == "in_domain"
    assert set(summary["validate"]) == {"part0", "part1", "all", *summary["merge"]}
    assert summary["best_candidate"] in ("part0", "part1")
    assert summary["collect"]["part0"]["written"] == 1 and summary["collect"]["all"]["written"] == 2
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert again.returncode == 0
    after = json.loads((root / "summary.json").read_text())
    assert after["train"] == summary["train"] and after["merge"] == summary["merge"]  # nothing redone
