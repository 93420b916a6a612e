"""Real multi-process runs on CPU through ``accelerate launch``: DDP over gloo and DeepSpeed ZeRO-2.

Each launch takes a few seconds (two Python processes importing torch); the first ZeRO-2 launch on a
fresh machine also builds DeepSpeed's shared-memory op (~50 s, cached afterwards).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from wam.core import checkpoint_folder as checkpoint
from wam.training.run_log import read_metrics

pytest.importorskip("deepspeed")

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "tests" / "_train_worker.py"
TOY = ROOT / "recipes" / "tiny" / "toy.yaml"
ACCELERATE = Path(sys.executable).with_name("accelerate")
COMMON = ["max_steps=8", "save_every=4", "log_every=1", "batch_size=8", "logging.tensorboard=false"]


def launch(out: Path, *overrides: str, deepspeed: bool = False, until: int | None = None) -> list[dict]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ACCELERATE_", "RANK", "WORLD_SIZE"))}
    env["OMP_NUM_THREADS"] = "1"
    if deepspeed:
        mode = ["--config_file", str(ROOT / "recipes" / "accelerate" / "cpu_zero2.yaml")]
    else:
        env["ACCELERATE_USE_CPU"] = "true"
        mode = ["--multi_gpu", "--num_processes", "2", "--num_machines", "1", "--mixed_precision", "no",
                "--dynamo_backend", "no"]
    cmd = [str(ACCELERATE), "launch", *mode, "--main_process_port", "0", str(WORKER),
           *(["--until", str(until)] if until else []), str(TOY), f"output_dir={out}", *COMMON, *overrides]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    return [json.loads((out / f"rank_{r}.json").read_text()) for r in range(2)]


def losses(out: Path) -> list[tuple[int, float]]:
    return [(r["step"], r["loss"]) for r in read_metrics(out / checkpoint.METRICS)]


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ddp") / "run"
    ranks = launch(out)
    assert [r["world"] for r in ranks] == [2, 2] and not ranks[0]["deepspeed"]
    assert ranks[0]["sha256"] == ranks[1]["sha256"]  # both ranks end with identical weights
    return out


def test_two_process_gloo_ranks_identical(ddp_run):
    state = json.loads((ddp_run / "checkpoint-8" / checkpoint.TRAINER_STATE / "state.json").read_text())
    assert state["world_size"] == 2
    assert (ddp_run / "checkpoint-8" / checkpoint.TRAINER_STATE / "rng" / "rank_1.pt").is_file()
    # the global batch is 2 x 8: one epoch of 256 samples is 16 steps
    assert read_metrics(ddp_run / checkpoint.METRICS)[-1]["epoch"] == pytest.approx(0.5)


@pytest.mark.slow
def test_two_process_resume_exact(ddp_run, tmp_path):
    out = tmp_path / "resumed"
    launch(out, until=6)
    ranks = launch(out, "resume_from=latest")
    assert ranks[0]["sha256"] == ranks[1]["sha256"]
    assert losses(out) == losses(ddp_run)
    assert ranks[0]["sha256"] == json.loads((ddp_run / "rank_0.json").read_text())["sha256"]


def test_zero2_on_cpu_matches_ddp(ddp_run, tmp_path):
    """ZeRO-2 partitions the optimizer state, not the maths: the same losses as DDP, identical ranks."""
    out = tmp_path / "zero2"
    ranks = launch(out, deepspeed=True)
    assert all(r["deepspeed"] for r in ranks) and ranks[0]["sha256"] == ranks[1]["sha256"]
    ds_state = out / "checkpoint-8" / checkpoint.TRAINER_STATE / "deepspeed" / "state"
    assert sorted(p.name for p in ds_state.glob("zero_pp_rank_*_optim_states.pt")) == [
        "zero_pp_rank_0_mp_rank_00_optim_states.pt", "zero_pp_rank_1_mp_rank_00_optim_states.pt"]
    assert (out / "checkpoint-8" / checkpoint.WEIGHTS).is_file()
    for (sa, la), (sb, lb) in zip(losses(out), losses(ddp_run), strict=True):
        assert sa == sb and la == pytest.approx(lb, rel=1e-6)


@pytest.mark.slow
def test_zero2_resume_is_exact(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    launch(a, deepspeed=True)
    launch(b, deepspeed=True, until=6)
    ranks = launch(b, "resume_from=latest", deepspeed=True)
    assert losses(a) == losses(b)
    assert ranks[0]["sha256"] == json.loads((a / "rank_0.json").read_text())["sha256"]
