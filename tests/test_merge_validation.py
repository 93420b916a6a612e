"""Merging trainer checkpoints through their recipe's task (wam/merge/validation.py), with the real trainer.

The small experiment: the toy task (wam/training/toy.py) trained by the real Trainer from the same
seed (same init) on three disjoint subsets of one regression problem; ``wam-merge`` on a held-out
set merges them into a model whose held-out loss is lower than every subset model's.
"""

import json
from pathlib import Path

import pytest
import torch
from _merge_helpers import one_thread

from wam.merge import cli, validation
from wam.merge.objective import ValidationObjective

TOY = Path(__file__).resolve().parents[1] / "recipes" / "tiny" / "toy.yaml"
SUBSET, STEPS, K = 48, 100, 3


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from wam.training.recipe import load_recipe
    from wam.training.toy import make_toy_tensors
    from wam.training.trainer import Trainer

    root = tmp_path_factory.mktemp("toy_runs")
    x, y = make_toy_tensors(SUBSET * K + 256, 16, 7, seed=0)

    def save(name, sl):
        d = root / name
        d.mkdir()
        torch.save({"x": x[sl], "y": y[sl]}, d / "toy.pt")
        return d

    held = save("held_out", slice(SUBSET * K, None))
    ckpts = []
    with one_thread():
        for i in range(K):
            data = save(f"subset{i}", slice(SUBSET * i, SUBSET * (i + 1)))
            recipe = load_recipe(TOY, [
                f"output_dir={root / f'run{i}'}", f"max_steps={STEPS}", f"save_every={STEPS}",
                "logging.tensorboard=false", f"data.path={data}", "data.n_val=0", "batch_size=16"])
            Trainer(recipe).fit()
            ckpts.append(root / f"run{i}" / f"checkpoint-{STEPS}")
    return ckpts, held


def _merge(ckpts, held, out, *extra):
    with one_thread():
        return cli.main(["--checkpoints", *map(str, ckpts), "--val-data", str(held), "--out", str(out),
                         "--batch-size", "64", *extra])


def test_subset_models_merge_into_a_better_held_out_model(runs, tmp_path):
    ckpts, held = runs
    for method in ("average", "greedy", "gradient"):
        out = tmp_path / method
        assert _merge(ckpts, held, out, "--method", method) == 0
        report = json.loads((out / "merge_report.json").read_text())
        assert report["validation"]["task"] == "toy_mlp" and report["validation"]["samples"] == 256
        assert report["merged_loss"] < min(report["candidate_losses"]), method
        assert not (out / "trainer_state").exists()
        assert sorted(p.name for p in out.iterdir()) == [
            "config.json", "merge_report.json", "model.safetensors", "model_config.json", "norm_stats.json"]
    g, a = (json.loads((tmp_path / m / "merge_report.json").read_text()) for m in ("gradient", "average"))
    assert g["merged_loss"] <= a["merged_loss"]


def test_merged_checkpoint_is_a_valid_candidate_and_scores_as_reported(runs, tmp_path):
    ckpts, held = runs
    assert _merge(ckpts, held, tmp_path / "m", "--method", "greedy") == 0
    report = json.loads((tmp_path / "m" / "merge_report.json").read_text())
    # rebuilt from its own recipe, the merged folder scores exactly the reported merged loss
    overrides = validation.val_data_override(validation.load_task(tmp_path / "m"), held)
    task = validation.load_task(tmp_path / "m", overrides)
    model = validation.load_model(task, tmp_path / "m")
    with one_thread():
        batches = validation.build_batches(task, 64, 16, use_all=True)
        obj = ValidationObjective(batches, loss_fn=validation.task_loss(task))
        assert obj(model) == pytest.approx(report["merged_loss"], rel=1e-12)
    # and it merges again like any checkpoint
    assert _merge([tmp_path / "m", ckpts[0]], held, tmp_path / "m2", "--method", "average") == 0


def test_task_batches_and_loss_are_fixed(runs):
    ckpts, held = runs
    task = validation.load_task(ckpts[0], [f"data.path={held}"])
    a = validation.build_batches(task, 32, 3, use_all=True)
    b = validation.build_batches(task, 32, 3, use_all=True)
    assert len(a) == 3 and all(torch.equal(x["x"], y["x"]) for x, y in zip(a, b, strict=True))
    spread = torch.cat([x["x"] for x in a])
    assert spread.shape[0] == 96  # evenly spaced over all 256 held-out items
    model = validation.load_model(task, ckpts[0])
    model.train()  # dropout on: the seeded global RNG must still fix the draws
    loss = validation.task_loss(task)
    g = torch.Generator().manual_seed(5)
    assert torch.equal(loss(model, a[0], g), loss(model, a[0], g))
    before = torch.random.get_rng_state()
    loss(model, a[0], g)
    assert torch.equal(before, torch.random.get_rng_state())  # the global RNG is restored


def test_task_route_bad_input(runs, tmp_path, capsys):
    ckpts, held = runs
    assert _merge(ckpts, tmp_path / "missing", tmp_path / "o") == 2
    assert "validation data not found" in capsys.readouterr().err
    assert cli.main(["--checkpoints", *map(str, ckpts), "--out", str(tmp_path / "o")]) == 2
    assert "val split" in capsys.readouterr().err  # data.n_val=0: the recipe has no val split
    assert not (tmp_path / "o").exists()
