"""The estimator and the value baseline: ranges, structure, stage input, checkpoints, the trainer task."""

from __future__ import annotations

import json

import pytest
import torch

from wam.policies.stage_advantage_estimator.model import MODEL_TYPE, AdvantageEstimator, EstimatorConfig


def _batch(cfg: EstimatorConfig, b: int = 6, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.image_size
    img = lambda: torch.randint(0, 256, (b, 3, h, w * cfg.n_views), generator=g, dtype=torch.uint8)  # noqa: E731
    return {
        "image_a": img(),
        "image_b": img(),
        "state_a": torch.randn(b, 8, generator=g),
        "state_b": torch.randn(b, 8, generator=g),
        "stage_a": torch.rand(b, generator=g),
        "stage_b": torch.rand(b, generator=g),
        "progress_a": torch.rand(b, generator=g),
        "progress_b": torch.rand(b, generator=g),
        "target": torch.rand(b, generator=g) * 2 - 1,
    }


def test_direct_output_range_and_stage_input():
    torch.manual_seed(0)
    model = AdvantageEstimator(EstimatorConfig(image_size=(16, 16), channels=(8, 8), dim=32)).eval()
    b = _batch(model.config)
    a = model.predict(b)
    assert a.shape == (6,) and a.abs().max() <= 1
    other = dict(b, stage_a=b["stage_a"] + 0.5)
    assert not torch.allclose(model.predict(other), a)  # g reaches the head
    losses = model.compute_loss(b)
    assert set(losses) == {"loss", "loss_adv", "mae"} and torch.equal(losses["loss"], losses["loss_adv"])


def test_value_baseline_is_a_difference_of_values():
    torch.manual_seed(0)
    cfg = EstimatorConfig(objective="value", use_stage=False, image_size=(16, 16), channels=(8, 8), dim=32)
    model = AdvantageEstimator(cfg).eval()
    b = _batch(cfg)
    va = model.value(b["image_a"], b["state_a"], b["stage_a"])
    vb = model.value(b["image_b"], b["state_b"], b["stage_b"])
    assert ((va >= 0) & (va <= 1)).all()
    torch.testing.assert_close(model.predict(b), vb - va)
    swapped = dict(b, image_a=b["image_b"], image_b=b["image_a"], state_a=b["state_b"], state_b=b["state_a"])
    torch.testing.assert_close(model.predict(swapped), -(vb - va))  # antisymmetric by construction
    assert model.stage_embed is None  # without stage input there is no unused weight (DDP)
    loss = model.compute_loss(b)
    want = 0.5 * ((va - b["progress_a"]) ** 2).mean() + 0.5 * ((vb - b["progress_b"]) ** 2).mean()
    torch.testing.assert_close(loss["loss"], want)
    with pytest.raises(RuntimeError, match="objective='value'"):
        AdvantageEstimator(EstimatorConfig(image_size=(16, 16), channels=(8, 8))).value(
            b["image_a"], b["state_a"], b["stage_a"]
        )


def test_save_and_load(tmp_path):
    model = AdvantageEstimator(
        EstimatorConfig(objective="value", image_size=(16, 16), channels=(8, 8), dim=32)
    )
    model.save_pretrained(tmp_path)
    cfg = json.loads((tmp_path / "model_config.json").read_text())
    assert cfg["model_type"] == MODEL_TYPE and cfg["objective"] == "value" and cfg["image_size"] == [16, 16]
    back = AdvantageEstimator.from_pretrained(tmp_path)
    assert back.config == model.config
    b = _batch(model.config)
    torch.testing.assert_close(back.predict(b), model.eval().predict(b))
    (tmp_path / "model_config.json").write_text(json.dumps({**cfg, "model_type": "world_action_model"}))
    with pytest.raises(ValueError, match="expected 'stage_advantage_estimator'"):
        AdvantageEstimator.from_pretrained(tmp_path)


def test_config_validation():
    with pytest.raises(ValueError, match="multiple of 2\\^3 = 8"):
        EstimatorConfig(image_size=(20, 20))
    with pytest.raises(ValueError, match="objective"):
        EstimatorConfig(objective="q")


def test_recipes_resolve_to_the_task():
    from wam.training.recipe import load_recipe

    direct = load_recipe("recipes/tiny/advantage.yaml", ["data.path=x"], check_paths=False)
    value = load_recipe("recipes/tiny/value_difference.yaml", ["data.path=x"], check_paths=False)
    assert direct.task == value.task == "stage_advantage_estimator"
    assert (direct.model.objective, value.model.objective, value.model.use_stage) == (
        "direct",
        "value",
        False,
    )
    assert direct.model.channels == value.model.channels and direct.data == value.data  # same encoder, data
