"""The world-action model through the trainer: the recipes describe [WAM-AC] (Appendix C), every tiny
variant trains on a LeRobot dataset, checkpoints load as wam-eval policies, resume is exact with
flow-matching noise."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from wam.core import checkpoint_folder as checkpoint
from wam.core.schema import ConfigError
from wam.policies.world_action_model.config import VARIANTS
from wam.training.recipe import load_recipe
from wam.training.run_log import read_metrics
from wam.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from data.synthetic import write_synthetic_dataset

    root = tmp_path_factory.mktemp("wam_data") / "ds"
    write_synthetic_dataset(root, [60, 90, 40], size=(64, 64))
    return root


def tiny(variant: str, data: Path, out: Path, *overrides: str):
    return load_recipe(
        RECIPES / "tiny" / f"{variant}.yaml",
        [f"data.path={data}", f"output_dir={out}", "logging.tensorboard=false", *overrides],
    )


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_recipes_set_the_model_variant_switches(variant):
    for scale in ("tiny", "libero"):
        r = load_recipe(RECIPES / scale / f"{variant}.yaml", check_paths=False)
        cfg = r.model.model_config()
        assert {k: getattr(cfg, k) for k in VARIANTS[variant]} == VARIANTS[variant], scale
        assert cfg.variant == variant and r.task == "world_action_model"
        assert r.output_dir == f"runs/{scale}/{variant}"


def test_libero_recipe_is_the_papers_setup():
    r = load_recipe(RECIPES / "libero" / "joint.yaml", check_paths=False)
    assert (r.max_steps, r.save_every, r.batch_size, r.seed) == (40000, 1000, 1, 42)
    assert r.mixed_precision == "bf16"
    assert (r.optim.lr, r.optim.weight_decay, r.optim.warmup_ratio) == (1e-5, 1e-5, 0.05)
    cfg = r.model.model_config()
    assert cfg.image_size == (160, 320) and cfg.video_frames == 33 and cfg.latent_frames == 9
    assert cfg.action_horizon == 24 and cfg.n_blocks == 4
    assert cfg.time_sampling == "uniform" and cfg.window == 4  # tau ~ U[0, 1]; one window, train = infer
    from wam.policies.world_action_model.model import WorldActionModel

    with torch.device("meta"):
        model = WorldActionModel(cfg)
    assert sum(p.numel() for p in model.backbone.parameters()) == 4_999_787_712
    with pytest.raises(ConfigError, match=r"model.pretrained = 'checkpoints/Wan2.2-TI2V-5B-Diffusers'"):
        load_recipe(RECIPES / "libero" / "joint.yaml")


def test_data_path_is_required(tmp_path):
    with pytest.raises(ConfigError, match=r"data.path = '/nowhere' \(dir not found\)"):
        load_recipe(RECIPES / "tiny" / "joint.yaml", ["data.path=/nowhere"])
    with pytest.raises(ConfigError, match="data: path is required"):
        load_recipe(RECIPES / "tiny" / "joint.yaml", ["data.path="])


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_tiny_variant_trains_and_saves_a_policy(variant, dataset, tmp_path):
    from wam.core.policy_interface import Observation
    from wam.core.policy_types import load_checkpoint_policy

    out = tmp_path / variant
    result = Trainer(tiny(variant, dataset, out, "max_steps=2", "save_every=2", "num_workers=0")).fit()
    recs = read_metrics(out / checkpoint.METRICS)
    assert [r["step"] for r in recs] == [1, 2]
    assert all(np.isfinite(r["loss"]) and "loss_action" in r and "loss_video" in r for r in recs)
    if variant == "action_only":
        assert recs[0]["loss"] == recs[0]["loss_action"]
    policy = load_checkpoint_policy(result.checkpoint, device="cpu")
    assert policy.model.config.variant == variant
    h, w = policy.image_size
    policy.reset("synthetic task 0")
    obs = Observation(
        images={c: np.zeros((h, w, 3), np.uint8) for c in ("agentview", "wrist")},
        state=np.zeros(8, np.float32),
        task="synthetic task 0",
    )
    chunk = policy.infer(obs)
    assert chunk.shape == (24, 7) and chunk.dtype == np.float32 and np.isfinite(chunk).all()


def test_wam_resume_is_exact(dataset, tmp_path):
    """Flow-matching noise and times come from the global RNG: restored per rank, they repeat exactly."""
    a, b = tmp_path / "a", tmp_path / "b"
    common = ["max_steps=4", "save_every=2", "num_workers=0"]
    Trainer(tiny("self_feedback", dataset, a, *common)).fit()
    Trainer(tiny("self_feedback", dataset, b, *common)).fit(until_step=3)
    Trainer(tiny("self_feedback", dataset, b, *common, "resume_from=latest")).fit()
    la = [(r["step"], r["loss"], r["loss_video"]) for r in read_metrics(a / checkpoint.METRICS)]
    assert la == [(r["step"], r["loss"], r["loss_video"]) for r in read_metrics(b / checkpoint.METRICS)]
    wa, wb = (checkpoint.load_weights(x / "checkpoint-4") for x in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_validation_split_and_stats_in_checkpoint(dataset, tmp_path):
    from data.normalize import load_stats

    out = tmp_path / "run"
    Trainer(
        tiny(
            "joint",
            dataset,
            out,
            "max_steps=2",
            "save_every=2",
            "eval_every=2",
            "eval_batches=1",
            "data.val_episodes=1",
            "num_workers=0",
        )
    ).fit()
    rec = read_metrics(out / checkpoint.METRICS)[-1]
    assert np.isfinite(rec["val/loss"]) and np.isfinite(rec["val/loss_action"])
    stats = load_stats(out / "checkpoint-2" / checkpoint.NORM_STATS)
    assert sorted(stats) == ["action", "observation.state"]
    with pytest.raises(ValueError, match="val_episodes=3: .* has only 3 episodes"):
        Trainer(tiny("joint", dataset, tmp_path / "x", "data.val_episodes=3")).fit()


def test_the_window_is_checked_before_training_starts(dataset, tmp_path):
    """A window longer than the clip, a clip whose blocks do not start at their chunk, and a checkpoint
    trained with another window: named errors before the first step."""
    with pytest.raises(ConfigError, match="window=5 is longer than the clip"):
        tiny("joint", dataset, tmp_path / "a", "model.window=5")
    stride = r"data.frame_stride=2 x model.frames_per_block=8 != model.action_horizon=24"
    with pytest.raises(ValueError, match=stride):
        Trainer(tiny("joint", dataset, tmp_path / "b", "data.frame_stride=2", "num_workers=0")).fit()
    first = tmp_path / "w2"
    once = ["max_steps=1", "save_every=1", "num_workers=0"]
    Trainer(tiny("joint", dataset, first, "model.window=2", *once)).fit()
    ckpt = first / "checkpoint-1"
    differs = r"model_config.json was trained with window=2, but the recipe has model.window=4"
    with pytest.raises(ValueError, match=r"model.init_from: .*" + differs):
        Trainer(tiny("joint", dataset, tmp_path / "c", f"model.init_from={ckpt}", "num_workers=0")).fit()
    with pytest.raises(ValueError, match=r"resume_from=latest: .*" + differs):
        Trainer(tiny("joint", dataset, first, "resume_from=latest", "max_steps=2", "num_workers=0")).fit()
    assert not (tmp_path / "c").exists() or not checkpoint.list_checkpoints(tmp_path / "c")


def test_train_script_writes_checkpoints_wam_eval_loads(dataset, tmp_path):
    """The real entry point in a fresh process; the checkpoint passes wam-eval's policy-spec check."""
    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ACCELERATE_")} | {"OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "train.py"),
            str(RECIPES / "tiny" / "joint.yaml"),
            f"data.path={dataset}",
            f"output_dir={out}",
            "max_steps=3",
            "save_every=3",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"last checkpoint {out / 'checkpoint-3'}" in proc.stdout
    ckpt = out / "checkpoint-3"
    for name in (checkpoint.WEIGHTS, checkpoint.MODEL_CONFIG, checkpoint.NORM_STATS, checkpoint.RECIPE):
        assert (ckpt / name).is_file()
    from eval.policy_specs import check_policy_spec

    assert check_policy_spec(str(ckpt)) == str(ckpt.resolve())


def test_gradient_checkpointing_recomputes_the_blocks_and_keeps_the_losses(dataset, tmp_path, monkeypatch):
    """``gradient_checkpointing=true`` reaches the model: every backbone block runs again in the backward
    pass (the recomputation that trades compute for activation memory; the memory itself is measured in
    ``benchmarks/training_memory.py --gradient-checkpointing``), and the losses do not change."""
    from wam.policies.world_action_model import backbone

    real = backbone.block_forward
    calls = {"n": 0}

    def counting(*args, **kwargs):
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(backbone, "block_forward", counting)
    runs, block_calls = {}, {}
    for flag in ("false", "true"):
        out = tmp_path / flag
        calls["n"] = 0
        trainer = Trainer(
            tiny(
                "joint",
                dataset,
                out,
                "max_steps=2",
                "save_every=2",
                "num_workers=0",
                f"gradient_checkpointing={flag}",
            )
        )
        trainer.fit()
        assert trainer.model.gradient_checkpointing == (flag == "true")
        runs[flag] = [r["loss"] for r in read_metrics(out / checkpoint.METRICS)]
        block_calls[flag] = calls["n"]
    layers = trainer.model.config.backbone.num_layers
    assert block_calls["false"] == 2 * layers  # two steps, one forward per block
    assert block_calls["true"] == 2 * block_calls["false"]  # each block recomputed in the backward pass
    assert runs["true"] == pytest.approx(runs["false"], rel=1e-6)


@pytest.mark.slow
@pytest.mark.sim
def test_tiny_recipe_on_a_collected_dataset(tmp_path):
    """``wam-data collect`` (oracle, one LIBERO episode) then a few training steps of every tiny variant."""
    import time

    from data.cli import main as wam_data

    data = tmp_path / "collected"
    assert (
        wam_data(
            [
                "collect",
                "--policy",
                "oracle",
                "--suites",
                "libero_spatial",
                "--tasks",
                "0",
                "--episodes",
                "1",
                "--image-size",
                "128",
                "128",
                "--out",
                str(data),
            ]
        )
        == 0
    )
    for variant in sorted(VARIANTS):
        t = time.monotonic()
        result = Trainer(tiny(variant, data, tmp_path / variant, "max_steps=3", "save_every=3")).fit()
        assert result.step == 3 and time.monotonic() - t < 60, variant


def test_the_world_action_model_trains_on_a_mixture_of_datasets(dataset, tmp_path):
    from data.synthetic import write_synthetic_dataset

    other = tmp_path / "other"
    write_synthetic_dataset(other, [50, 70], size=(64, 64))
    out = tmp_path / "run"
    mix = f"[{{path: {dataset}, weight: 1}}, {{path: {other}, weight: 3}}]"
    recipe = tiny("joint", "", out, f"data.mix={mix}", "max_steps=2", "save_every=2", "eval_every=2",
                  "eval_batches=1", "data.val_episodes=1", "num_workers=0")
    Trainer(recipe).fit()
    assert np.isfinite(read_metrics(out / checkpoint.METRICS)[-1]["val/loss"])  # both parts' held-out clips
    prov = json.loads((out / "checkpoint-2" / "provenance.json").read_text())
    assert [(p["path"], p["share"], p["episodes"]) for p in prov["mixture"]] == [
        (str(dataset), 0.25, 2),  # each part holds out its last episode
        (str(other), 0.75, 1),
    ]
