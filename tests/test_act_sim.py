"""ACT and ACTSmooth end to end on the real simulator: trained by the common trainer on two oracle
demonstrations, each replays its own demonstration's scene in a closed loop and succeeds (vanilla ACT with
whole chunks, ACTSmooth through prefix_async, its committed-prefix loop)."""

from __future__ import annotations

import json

import pytest

from data.collect import collect, expand_items

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two oracle demonstrations of libero_spatial task 0 from init states 0 and 1, without cameras."""
    out = tmp_path_factory.mktemp("act") / "demos"
    assert (
        collect(expand_items(["libero_spatial"], [0], range(2)), out, cameras=(), progress=False)["written"]
        == 2
    )
    return out


@pytest.mark.parametrize("recipe,steps", [("libero_spatial", 300), ("libero_spatial_smooth", 600)])
def test_overfit_two_demos_and_replay_the_closed_loop(demos, tmp_path, recipe, steps):
    """ACTSmooth needs more steps: its chunk continues its own prefix, so an error at a chunk's end carries
    into the next chunk, where vanilla ACT re-plans from the observation alone."""
    from eval.runner import EvalConfig, evaluate
    from wam.training.cli import main as wam_train

    run = tmp_path / "run"
    rc = wam_train(
        [
            f"recipes/act/{recipe}.yaml",
            f"data.path={demos}",
            f"output_dir={run}",
            f"max_steps={steps}",
            f"save_every={steps}",
            "eval_every=0",
            "log_every=100",
            "batch_size=32",
            "data.val_episodes=0",
            "optim.lr=1e-3",
            "optim.warmup_ratio=0.02",
            "model.dim=64",
        ]
    )
    assert rc == 0
    ckpt = run / f"checkpoint-{steps}"
    config = json.loads((ckpt / "model_config.json").read_text())
    assert config["model_type"] == "act" and config["max_delay"] == (2 if recipe.endswith("smooth") else 0)
    doc = evaluate(
        EvalConfig(
            policy=str(ckpt),
            suites=("libero_spatial",),
            tasks=(0,),
            trials=1,
            out=str(tmp_path / "ev"),
            allow_training_scenes=True,
        ),  # the replay of its own demonstration's scene, on purpose
        show_progress=False,
    )
    assert doc["config"]["execution"] == ("prefix_async" if recipe.endswith("smooth") else "sync")
    assert doc["n_errors"] == 0 and doc["suites"]["libero_spatial"]["success_rate"] == 1.0
