"""benchmarks/gpu_5b.py, CPU-sized: every section of the prepared GPU run works (timings mean nothing)."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_gpu_5b_script_runs_its_cpu_preset(tmp_path):
    out = tmp_path / "cpu.json"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "gpu_5b.py"),
            "--preset",
            "cpu",
            "--dtype",
            "fp32",
            "--repeats",
            "1",
            "--steps",
            "2",
            "--device",
            "cpu",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["preset"] == "cpu" and r["variant"] == "joint" and r["backbone_parameters"] > 0
    from wam.policies.world_action_model.config import get_config
    from wam.policies.world_action_model.token_layout import training_layout

    train = r["train"]
    assert train["gradient_checkpointing"] and train["seconds_per_step"] > 0
    assert 0 < train["mfu"] < 1 and train["model_tflops_per_step"] > 0
    inference = r["inference"]
    assert inference["actions_per_chunk"] == 24 and inference["window"] == 4
    assert (
        inference["with_context_cache"]["ms_per_chunk"] > 0
        and inference["without_context_cache"]["ms_per_chunk"] > 0
    )
    att = r["attention"]
    cfg = get_config("wan22_ti2v_5b", "joint", image_size=(32, 64))
    assert att["tokens"] == training_layout(cfg).size and 0 < att["kept_fraction"] < 1
    assert att["max_abs_difference"] < 1e-4  # flex attention with the BlockMask = SDPA with the dense mask
