"""Merging candidates whose normalisation statistics differ (privileged-state flow policies trained on
datasets of different action spread): every weight vector is scored exactly as its merged checkpoint runs,
so the reported loss is the written checkpoint's, evaluated afresh."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _merge_helpers import one_thread

from data.lerobot_layout import DatasetError
from data.normalize import load_stats
from data.synthetic import write_synthetic_state_dataset
from wam.merge import cli, validation
from wam.merge.objective import ValidationObjective
from wam.policies.privileged_state_tiny import OBJECTS, TASK

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "state" / "libero_spatial.yaml"
TINY = ["model.dim=32", "model.heads=2", "model.encoder_layers=1", "model.expert_layers=1", "batch_size=16",
        "data.val_episodes=0", "eval_every=0", "log_every=10", "max_steps=30", "save_every=30",
        "optim.lr=1e-3"]


@pytest.fixture(scope="module")
def candidates(tmp_path_factory) -> tuple[list[Path], Path]:
    from wam.training.cli import main as wam_train

    root = tmp_path_factory.mktemp("merge_stats")
    held = root / "held"  # the recovery split the candidates' recipes name
    write_synthetic_state_dataset(held, [50], OBJECTS, TASK, seed=7, action_scale=0.5, first_trial=1200,
                                  failure="partial_drop")
    ckpts = []
    for i, scale in enumerate((0.2, 0.8)):  # other action spreads: other q01 / q99
        data = root / f"data{i}"
        write_synthetic_state_dataset(data, [40, 30], OBJECTS, TASK, seed=i, action_scale=scale)
        with one_thread():
            run = [str(RECIPE), f"data.path={data}", f"output_dir={root / f'run{i}'}", *TINY]
            assert wam_train([*run, f"data.recovery_split={held}"]) == 0
        ckpts.append(root / f"run{i}" / "checkpoint-30")
    return ckpts, held


def test_each_weight_vector_is_scored_as_its_merged_checkpoint_runs(candidates, tmp_path):
    ckpts, held = candidates
    a, b = (load_stats(c / "norm_stats.json") for c in ckpts)
    assert not np.allclose(a["action"].q99, b["action"].q99)
    out = tmp_path / "merged"
    with one_thread():
        assert cli.main(["--checkpoints", *map(str, ckpts), "--out", str(out), "--method", "greedy",
                         "--batch-size", "32", "--val-batches", "4"]) == 0
    report = json.loads((out / "merge_report.json").read_text())
    # no --val-data: the DAgger recovery split the candidates' recipes name scored the weights
    assert report["validation"]["data"] == str(held) and "recovery split" in report["validation"]["source"]
    w = report["weights"]
    assert report["validation"]["normalisations"] >= 2  # the candidates' statistics differ: one set per mix
    assert "mixed with its weights" in report["validation"]["stats"]
    written = load_stats(out / "norm_stats.json")  # the checkpoint carries the weights' mix of statistics
    np.testing.assert_allclose(written["action"].q99, w[0] * a["action"].q99 + w[1] * b["action"].q99)
    # rebuilt from its own recipe and statistics, the merged folder scores exactly the reported merged loss
    task = validation.load_task(out, validation.val_data_override(validation.load_task(out), held))
    build = validation.stats_batches(out, validation.val_data_override(task, held), tmp_path, 32, 4, 0, True)
    with one_thread():
        batches = build(written)
        objective = ValidationObjective(batches, loss_fn=validation.task_loss(task))
        assert objective(validation.load_model(task, out)) == pytest.approx(report["merged_loss"], rel=1e-9)
        # and a candidate's loss in the report is its own, on data normalised with its own statistics
        own = ValidationObjective(build(a), loss_fn=validation.task_loss(task))
        own_loss = own(validation.load_model(task, ckpts[0]))
        assert own_loss == pytest.approx(report["candidate_losses"][0], rel=1e-9)


def test_a_recovery_split_without_recoveries_or_trained_on_is_refused_before_training(candidates, tmp_path):
    from wam.training.recipe import load_recipe
    from wam.training.trainer import Trainer

    clean = tmp_path / "clean"
    write_synthetic_state_dataset(clean, [20], OBJECTS, TASK)
    recipe = load_recipe(RECIPE, [f"data.path={clean}", f"output_dir={tmp_path / 'r'}", *TINY,
                                  f"data.recovery_split={clean}"])
    with pytest.raises(ValueError, match=r"recovery_split=.*clean is also a training dataset"):
        Trainer(recipe).fit()
    recipe = load_recipe(RECIPE, [f"data.path={candidates[1]}", f"output_dir={tmp_path / 'r2'}", *TINY,
                                  f"data.recovery_split={clean}"])
    with pytest.raises(DatasetError, match=r"recovery_split=.*clean: no recovery episodes"):
        Trainer(recipe).fit()
