"""``wam-eval watch`` / ``wam-eval curve`` over real training runs (the evaluation itself is the LIBERO
runner in the slow test; the fast ones swap in a scorer that writes the runner's metrics.json format)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from _plot_helpers import assert_plot

from eval.curve import collect, curve, variant_of
from eval.metrics import aggregate
from eval.runner import EvalConfig
from eval.watch import eval_dir, watch
from wam.core import checkpoint_folder as checkpoint
from wam.core.fileio import write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
BASE = EvalConfig(policy="zero", suites=("libero_spatial",), tasks=(0,), trials=2, max_steps=5)


pytestmark = pytest.mark.usefixtures("one_thread")


def scorer(seen: list):
    """Writes metrics.json like the runner would: progress grows with the checkpoint's step."""

    def evaluate(cfg: EvalConfig) -> dict:
        ckpt = Path(cfg.policy)
        assert checkpoint.has_weights(ckpt) and checkpoint.is_model_folder(ckpt)  # complete when seen
        step = checkpoint.checkpoint_step(ckpt)
        seen.append(step)
        stage = min(4, step // 10)
        episodes = {
            ("libero_spatial", 0, t): {
                "trial": t,
                "seed": 7,
                "success": stage == 4,
                "episode_progress": stage / 4,
                "max_stages": [stage],
                "steps": 5,
                "n_queries": 1,
                "seconds": 0.1,
                "error": None,
            }
            for t in range(cfg.trials)
        }
        from eval.policy_specs import policy_identity

        config = {**cfg.to_json(), "policy_identity": policy_identity(cfg.policy)}  # as validated() sets it
        doc = aggregate(config, episodes)
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        write_json_atomic(Path(cfg.out) / "metrics.json", doc)
        return doc

    return evaluate


def train_toy(out: Path, *overrides: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ACCELERATE_")} | {"OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [
            sys.executable,
            str(ROOT / "scripts" / "train.py"),
            str(ROOT / "recipes" / "tiny" / "toy.yaml"),
            f"output_dir={out}",
            "logging.tensorboard=false",
            *overrides,
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_watch_follows_a_live_run_to_its_last_checkpoint(tmp_path):
    run = tmp_path / "run"
    proc = train_toy(run, "max_steps=60", "save_every=10", "keep_last=0")
    seen: list[int] = []
    result: dict = {}
    t = threading.Thread(
        target=lambda: result.update(
            done=watch(
                run.parent / "run",
                BASE,
                poll=0.05,
                idle_timeout=120,
                evaluate=scorer(seen),
                log=lambda _: None,
            )
        )
    )
    run.mkdir(parents=True)
    t.start()
    _, err = proc.communicate(timeout=240)
    t.join(timeout=240)
    assert proc.returncode == 0, err[-2000:]
    assert not t.is_alive() and sorted(seen) == [10, 20, 30, 40, 50, 60]  # each once, the last one included
    assert [s for s, _ in result["done"]] == sorted(seen)
    assert eval_dir(run, 60).joinpath("metrics.json").is_file()
    # a restart finds everything evaluated and returns at once
    assert watch(run, BASE, evaluate=scorer(seen), log=lambda _: None) == [] and len(seen) == 6


def test_watch_every_and_curve(tmp_path):
    run = tmp_path / "run"
    assert train_toy(run, "max_steps=40", "save_every=10").wait(timeout=240) == 0
    seen: list[int] = []
    watch(run, BASE, every=20, once=True, evaluate=scorer(seen), log=lambda _: None)
    assert seen == [20, 40]
    curves = curve([run], labels=["toy"])
    pts = curves["toy"]
    assert [p.step for p in pts] == [20, 40] and [p.progress for p in pts] == [0.5, 1.0]
    assert pts[-1].success_rate == 1.0 and pts[0].success_rate == 0.0
    assert_plot(run / "eval" / "curve.png", (456, 1200))  # 10 x 3.8 inches at 120 dpi
    doc = json.loads((run / "eval" / "curve.json").read_text())
    assert doc["toy"]["points"][0]["step"] == 20 and doc["toy"]["variant"] is None
    assert variant_of(run) is None  # the toy task has no WAM switches
    assert collect(run) == pts


def test_curve_names_a_missing_evaluation(tmp_path):
    with pytest.raises(FileNotFoundError, match="wam-eval watch"):
        collect(tmp_path)


@pytest.mark.slow
@pytest.mark.sim
def test_real_watch_and_curve_on_tiny_wam_checkpoints(tmp_path):
    """Tiny joint model, two checkpoints, real LIBERO episodes (5 steps each), through the CLI."""
    from data.synthetic import write_synthetic_dataset

    write_synthetic_dataset(tmp_path / "ds", [60, 70], size=(64, 64))
    run = tmp_path / "joint"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ACCELERATE_")} | {"OMP_NUM_THREADS": "1"}
    train = [
        sys.executable,
        str(ROOT / "scripts" / "train.py"),
        str(ROOT / "recipes/tiny/joint.yaml"),
        f"data.path={tmp_path / 'ds'}",
        f"output_dir={run}",
        "max_steps=4",
        "save_every=2",
    ]
    assert subprocess.run(train, cwd=ROOT, env=env, capture_output=True, timeout=300).returncode == 0
    cli = [sys.executable, "-m", "eval.cli"]
    w = subprocess.run(
        [
            *cli,
            "watch",
            str(run),
            "--suites",
            "libero_spatial",
            "--tasks",
            "0",
            "--trials",
            "1",
            "--max-steps",
            "5",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert w.returncode == 0, w.stderr[-3000:]
    for step in (2, 4):  # one real episode each (an untrained model may end it with a bad-action error)
        assert json.loads(eval_dir(run, step).joinpath("metrics.json").read_text())["n_episodes"] == 1
    c = subprocess.run(
        [*cli, "curve", str(run)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert c.returncode == 0 and "| joint | 4 |" in c.stdout, c.stderr[-2000:]
    assert variant_of(run) == "joint"
