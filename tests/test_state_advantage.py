"""[Chi0]'s stage-advantage indicator in the privileged-state flow policy: an input added to the instruction
token (dropped to "unknown" in training, the deployment value in closed loop) and a loss weight."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from data.synthetic import write_synthetic_state_dataset
from wam.policies.privileged_state_tiny import OBJECTS, TASK, tiny_observation

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "state" / "libero_spatial.yaml"
TINY = ["model.dim=32", "model.heads=2", "model.encoder_layers=1", "model.expert_layers=1", "batch_size=16",
        "data.val_episodes=0", "eval_every=0", "log_every=10", "max_steps=20", "save_every=20"]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("adv") / "data"
    write_synthetic_state_dataset(root, [40, 30], OBJECTS, TASK, advantage=True)
    return root


def _task(data: Path, out: Path, *overrides: str):
    from wam.training.recipe import load_recipe
    from wam.training.task import resolve_task

    recipe = load_recipe(RECIPE, [f"data.path={data}", f"output_dir={out}", *TINY, *overrides])
    return resolve_task(recipe.task)(recipe)


def test_each_frame_carries_its_label_and_conditions_the_policy(labelled, tmp_path):
    from wam.training.cli import main as wam_train

    task = _task(labelled, tmp_path / "x", "model.advantage_condition=true", "data.advantage_key=advantage")
    sets = task.build_datasets()
    item = sets.train[12]
    assert item["advantage"] == 0.0 and sets.train[7]["advantage"] == 1.0  # frame 12: (12 // 5) % 2 = 0
    run = tmp_path / "run"
    args = [str(RECIPE), f"data.path={labelled}", f"output_dir={run}", *TINY, "optim.lr=3e-3",
            "model.advantage_condition=true", "data.advantage_key=advantage"]
    assert wam_train(args) == 0
    from wam.core.policy_types import load_model

    model = load_model(run / "checkpoint-20").eval()
    batch = {k: torch.from_numpy(np.stack([sets.train[i][k] for i in range(8)])) for k in sets.train[0]}
    with torch.no_grad():
        torch.manual_seed(0)
        pos = model.compute_loss({**batch, "advantage": torch.ones(8)})["loss"]
        torch.manual_seed(0)
        neg = model.compute_loss({**batch, "advantage": torch.zeros(8)})["loss"]
    assert float(pos) != float(neg)  # the indicator reaches the action expert
    from wam.policies.state_flow_policy.policy import StateFlowPolicy

    policy = StateFlowPolicy.from_checkpoint(run / "checkpoint-20")
    obs = tiny_observation(np.random.default_rng(0))

    def act(deploy: str) -> np.ndarray:
        policy.model.advantage.deploy = deploy
        policy.reset(TASK)
        return policy.infer(obs)

    assert not np.allclose(act("positive"), act("negative"))  # closed loop: conditioned on the deploy value


def test_a_missing_label_column_and_the_loss_weight(labelled, tmp_path):
    with pytest.raises(ValueError, match="data.advantage_key=advantage"):
        _task(labelled, tmp_path / "a", "model.advantage_condition=true").build_datasets()
    write_synthetic_state_dataset(tmp_path / "plain", [20], OBJECTS, TASK)
    from data.lerobot_layout import DatasetError

    with pytest.raises(DatasetError, match="no advantage column 'advantage'"):
        _task(tmp_path / "plain", tmp_path / "b", "model.advantage_condition=true",
              "data.advantage_key=advantage").build_datasets()
    weighted = ("model.advantage_weight_negative=0", "data.advantage_key=advantage")
    task = _task(labelled, tmp_path / "c", *weighted)
    sets = task.build_datasets()
    model = task.build_model().eval()
    negatives = [i for i in range(len(sets.train)) if sets.train[i]["advantage"] == 0.0][:8]
    batch = {k: torch.from_numpy(np.stack([sets.train[i][k] for i in negatives])) for k in sets.train[0]}
    with torch.no_grad():
        assert float(model.compute_loss(batch)["loss"]) == 0.0  # negative samples carry no weight
    batch["advantage"] = torch.ones(len(negatives))
    with torch.no_grad():
        assert float(model.compute_loss(batch)["loss"]) > 0.0
