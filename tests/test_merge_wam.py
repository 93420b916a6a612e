"""The real small experiment: tiny world-action models, trained by the real trainer, merged by wam-merge.

A base WorldActionModel (recipes/tiny/action_only.yaml) is trained on two tasks whose actions sit in two
different modes; it is fine-tuned (``model.init_from``) on each task alone, on disjoint episodes. On
held-out episodes of both tasks the merge scores lower than each fine-tuned model, and the merged folder
loads as a wam-eval policy like any checkpoint.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from _merge_helpers import one_thread

from wam.merge import cli

ROOT = Path(__file__).resolve().parents[1]
SIZE = (64, 64)
MODES = [np.array([0.6, 0.3, -0.4, 0.0, 0.2, -0.2, 1.0]), np.array([-0.5, -0.2, 0.5, 0.3, -0.3, 0.1, -1.0])]


def _episode(e: int, task: int, length: int = 48, seed: int = 0):
    """Coded frames (colour = episode), random-walk state, actions = the task's mode + noise."""
    from data.features import AGENTVIEW, WRIST
    from data.synthetic import frame_code_image
    from data.writer import Episode

    rng = np.random.default_rng((seed, e))
    views = {AGENTVIEW: np.stack([frame_code_image(e, t, SIZE, 0) for t in range(length)]),
             WRIST: np.stack([frame_code_image(e, t, SIZE, 1) for t in range(length)])}
    state = np.cumsum(rng.normal(scale=0.01, size=(length, 8)), 0).astype(np.float32)
    action = np.clip(MODES[task] + rng.normal(scale=0.1, size=(length, 7)), -1, 1).astype(np.float32)
    return Episode(task=f"task {task}", frames=views, columns={"observation.state": state, "action": action},
                   meta={"success": True})


def _dataset(path: Path, episodes) -> Path:
    from data.features import Schema, libero_features
    from data.writer import DatasetWriter

    with DatasetWriter(path, Schema(libero_features(SIZE))) as w:
        for ep in episodes:
            w.add(ep)
    return path


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    from wam.training.recipe import load_recipe
    from wam.training.trainer import Trainer

    root = tmp_path_factory.mktemp("wam_merge")
    subsets = [_dataset(root / f"task{k}", [_episode(10 * k + j, k) for j in range(2)]) for k in range(2)]
    both = _dataset(root / "both", [_episode(10 * k + j, k) for k in range(2) for j in range(2)])
    held_out = _dataset(root / "held_out", [_episode(10 * k, k, seed=1) for k in range(2)])
    stats = both / "meta" / "stats.json"  # one normalisation for every run, as for models meant to merge

    def train(name, data, steps, lr, init=None):
        over = [f"data.path={data}", f"output_dir={root / name}", "logging.tensorboard=false",
                f"max_steps={steps}", f"save_every={steps}", "num_workers=0", f"data.stats={stats}",
                "batch_size=2", f"optim.lr={lr}", *([f"model.init_from={init}"] if init else [])]
        Trainer(load_recipe(ROOT / "recipes" / "tiny" / "action_only.yaml", over)).fit()
        return root / name / f"checkpoint-{steps}"

    with one_thread():
        base = train("base", both, 100, 1e-3)
        candidates = [train(f"finetune{k}", subsets[k], 40, 3e-4, init=base) for k in range(2)]
    return candidates, held_out


@pytest.mark.parametrize("method", ["average", "gradient"])
def test_fine_tuned_subset_models_merge_into_a_better_held_out_model(experiment, tmp_path, method):
    candidates, held_out = experiment
    out = tmp_path / method
    with one_thread():
        rc = cli.main(["--checkpoints", *map(str, candidates), "--method", method, "--out", str(out),
                       "--val-data", str(held_out), "--batch-size", "8", "--val-batches", "4",
                       "--iterations", "8"])
    assert rc == 0
    report = json.loads((out / "merge_report.json").read_text())
    assert report["validation"]["task"] == "world_action_model" and report["validation"]["samples"] == 32
    assert "identical in every candidate" in report["validation"]["stats"]
    assert report["merged_loss"] < min(report["candidate_losses"]), report
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json", "merge_report.json", "model.safetensors", "model_config.json", "norm_stats.json",
        "provenance.json"]  # provenance: the candidates' training scenes, for wam-eval's guard

    from wam.core.policy_interface import Observation
    from wam.core.policy_types import load_checkpoint_policy

    policy = load_checkpoint_policy(out, device="cpu")
    h, w = policy.image_size
    policy.reset("task 0")
    images = {c: np.zeros((h, w, 3), np.uint8) for c in ("agentview", "wrist")}
    chunk = policy.infer(Observation(images=images, state=np.zeros(8, np.float32), task="task 0"))
    assert chunk.shape == (24, 7) and np.isfinite(chunk).all()
    # the policy holds exactly the weighted sum of the candidates' weights
    from wam.core.checkpoint_folder import load_weights

    src = [load_weights(c) for c in candidates]
    merged = load_weights(out)
    name = next(k for k in merged if merged[k].is_floating_point() and not torch.equal(src[0][k], src[1][k]))
    want = sum(wi * s[name].double() for wi, s in zip(report["weights"], src, strict=True))
    assert torch.equal(merged[name], want.to(merged[name].dtype))


@pytest.mark.slow
@pytest.mark.sim
def test_eval_flag_runs_wam_eval_on_the_merge_in_libero(experiment, tmp_path):
    """The real glue: wam-merge starts wam-eval (a subprocess) on the merged folder, one short episode."""
    candidates, _ = experiment
    out = tmp_path / "merged"
    rc = cli.main(["--checkpoints", *map(str, candidates), "--method", "average", "--no-validation",
                   "--out", str(out), "--eval-suites", "libero_spatial", "--eval-trials", "1",
                   "--eval-args", "--tasks 0 --max-steps 4 --quiet"])
    report = json.loads((out / "merge_report.json").read_text())
    assert report["eval"]["out"] == str(tmp_path / "merged_eval")
    assert report["eval"]["returncode"] == 0 and rc == 0
    assert report["eval"]["metrics"]["n_episodes"] == 1  # the episode ran on the merged policy
