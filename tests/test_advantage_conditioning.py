"""The advantage indicator reaches the world-action model: loss, dropout, closed loop, checkpoints."""

from __future__ import annotations

import pytest
import torch
from _wam_helpers import gen, tiny_model

from wam.policies.advantage_conditioning import POSITIVE, UNKNOWN, AdvantageConditioner, advantage_prompt
from wam.policies.world_action_model.batch import make_example_batch
from wam.policies.world_action_model.model import WorldActionModel
from wam.policies.world_action_model.sampling import ClosedLoopSession


def _batch(model, adv, mask=(True, True)):
    batch = make_example_batch(model.config, 2, with_latents=True)
    batch["advantage"] = torch.tensor(adv, dtype=torch.float32)
    batch["advantage_mask"] = torch.tensor(mask)
    return batch


def _loss(model, batch, seed=5):
    with torch.no_grad():
        return float(model.compute_loss(batch, generator=gen(seed))["loss"])


def test_off_by_default_and_weights_unchanged():
    model = tiny_model("joint")
    assert not model.config.advantage_condition and model.extra_conditioner is None
    assert not any(k.startswith("extra_conditioner") for k in model.state_dict())


def test_indicator_changes_the_loss_and_gets_gradients():
    model = tiny_model("joint", advantage_condition=True).eval()  # eval: no dropout
    pos, neg = _loss(model, _batch(model, [1.0, 1.0])), _loss(model, _batch(model, [0.0, 0.0]))
    unknown = _loss(model, _batch(model, [1.0, 1.0], mask=(False, False)))
    assert len({pos, neg, unknown}) == 3
    assert _loss(model, _batch(model, [1.0, 1.0])) == pos  # deterministic given the noise seed
    out = model.train().compute_loss(_batch(model, [1.0, 0.0]), generator=gen(5))
    out["loss"].backward()
    grad = model.extra_conditioner.table.weight.grad
    assert grad is not None and grad.abs().sum() > 0


def test_dropout_replaces_the_indicator_by_unknown_in_training_only():
    cond = AdvantageConditioner(8, dropout=1.0)
    batch = {"advantage": torch.tensor([1.0, 0.0, 1.0]), "advantage_mask": torch.tensor([True, True, False])}
    assert cond.train().indices(batch).tolist() == [UNKNOWN] * 3
    assert cond.eval().indices(batch).tolist() == [POSITIVE, 0, UNKNOWN]
    half = AdvantageConditioner(8, dropout=0.5).train()
    torch.manual_seed(0)
    idx = half.indices({"advantage": torch.ones(4000)})
    assert 0.45 < (idx == UNKNOWN).float().mean() < 0.55  # both branches are trained
    with pytest.raises(KeyError, match="advantage_key"):
        cond.indices({"task": ["x"]})


def test_closed_loop_is_conditioned_on_the_deployment_value():
    model = tiny_model("joint", advantage_condition=True).eval()
    frame = torch.zeros(1, 3, *model.config.image_size)

    def act(deploy: str | None = None, condition: torch.Tensor | None = None) -> torch.Tensor:
        if deploy is not None:
            model.extra_conditioner.deploy = deploy
        s = ClosedLoopSession(model, steps=3, seed=7)
        s.reset("put the bowl on the plate")
        s.condition = condition
        return s.step(frame, torch.zeros(1, 8)).actions

    positive, negative = act("positive"), act("negative")
    assert not torch.allclose(positive, negative)
    model.extra_conditioner.deploy = "positive"
    explicit = act(condition=model.extra_conditioner.table.weight[POSITIVE][None].detach())
    torch.testing.assert_close(positive, explicit)  # the default is exactly "positive"


def test_checkpoint_round_trip_keeps_the_conditioner(tmp_path):
    model = tiny_model("joint", advantage_condition=True, advantage_dropout=0.25, advantage_deploy="negative")
    model.save_pretrained(tmp_path)
    back = WorldActionModel.from_pretrained(tmp_path)
    assert back.config.advantage_condition and back.extra_conditioner.deploy == "negative"
    assert back.extra_conditioner.dropout == 0.25
    torch.testing.assert_close(back.extra_conditioner.table.weight, model.extra_conditioner.table.weight)


def test_config_validation_and_prompt_suffix():
    from wam.policies.world_action_model.config import get_config

    with pytest.raises(ValueError, match="advantage_dropout"):
        get_config("tiny", advantage_dropout=1.5)
    with pytest.raises(ValueError, match="advantage_deploy"):
        get_config("tiny", advantage_deploy="maybe")
    assert advantage_prompt("open the drawer", True) == "open the drawer Advantage: positive"
    assert advantage_prompt("open the drawer", False).endswith("Advantage: negative")
    assert advantage_prompt("open the drawer", None) == "open the drawer"


def test_each_block_is_conditioned_on_its_own_label():
    """Per-block labels: flipping the label of the second block changes the loss; a per-clip label equals
    the same label on every block."""
    model = tiny_model("joint", advantage_condition=True).eval()
    n = model.config.n_blocks
    assert n >= 2

    def loss(adv):
        return _loss(model, _batch(model, adv, mask=[[True] * n] * 2))

    same = [[1.0] * n, [1.0] * n]
    flipped = [[1.0, 0.0, *[1.0] * (n - 2)], [1.0] * n]
    assert loss(same) != loss(flipped)
    per_clip = _loss(model, _batch(model, [1.0, 1.0]))
    assert per_clip == pytest.approx(loss(same), rel=1e-6)


def test_the_indicator_weights_the_loss_of_negative_blocks():
    from wam.policies.advantage_conditioning import advantage_weights

    batch = {"advantage": torch.tensor([[1.0, 0.0], [0.0, 1.0]]),
             "advantage_mask": torch.tensor([[True, True], [False, True]])}
    assert advantage_weights(batch, 0.25, (2, 2)).tolist() == [[1.0, 0.25], [1.0, 1.0]]  # masked: unknown
    model = tiny_model("joint")  # no conditioning: the weight alone changes what is learned
    n = model.config.n_blocks
    negative_first = [[0.0, *[1.0] * (n - 1)]] * 2
    weighted = tiny_model("joint", advantage_weight_negative=0.0).eval()
    weighted.load_state_dict(model.state_dict())
    full = _loss(model.eval(), _batch(model, negative_first, mask=[[True] * n] * 2))
    assert _loss(weighted, _batch(model, negative_first, mask=[[True] * n] * 2)) != full
    all_positive = [[1.0] * n] * 2
    assert _loss(weighted, _batch(model, all_positive, mask=[[True] * n] * 2)) == pytest.approx(
        _loss(model, _batch(model, all_positive, mask=[[True] * n] * 2)), rel=1e-6)
    with pytest.raises(ValueError, match="advantage_weight_negative=2"):
        tiny_model("joint", advantage_weight_negative=2.0)
