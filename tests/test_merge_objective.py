"""The deterministic validation objective (wam/merge/objective.py)."""

import pytest
import torch
from _merge_helpers import TinyFlowPolicy, as_batches, concat, one_thread, task_data

from wam.merge.objective import ValidationObjective, batch_size


def _setup():
    torch.manual_seed(0)
    model = TinyFlowPolicy()
    batches = as_batches(concat(task_data(0, 40), task_data(1, 30)), 32)  # sizes 32, 32, 6
    return model, batches


def test_same_weights_same_loss_and_the_draws_are_fixed_per_batch():
    model, batches = _setup()
    with one_thread():
        obj = ValidationObjective(batches, seed=7)
        a, b = obj(model), obj(model)
        assert a == b  # deterministic: a fresh draw per call would differ
        def loss(batch, generator=None):
            with torch.no_grad():
                return float(model.compute_loss(batch, generator=generator)["loss"])

        fresh = [sum(s * loss(bt) for s, bt in zip(obj.shares, batches, strict=True)) for _ in range(2)]
        assert fresh[0] != fresh[1]  # ...as the unseeded objective does
        # batch b is scored with its own generator seeded seed + b, sample-weighted
        seeded = [loss(bt, torch.Generator().manual_seed(7 + i)) for i, bt in enumerate(batches)]
        want = sum(len(bt["task"]) * v for bt, v in zip(batches, seeded, strict=True)) / 70
        assert a == pytest.approx(want, rel=1e-12)
        assert ValidationObjective(batches, seed=8)(model) != a


def test_value_and_grad_matches_plain_autograd():
    model, batches = _setup()
    with one_thread():
        obj = ValidationObjective(batches, seed=3)
        params = {k: v.detach().clone() for k, v in model.named_parameters() if k.startswith("net.")}
        loss, grads = obj.value_and_grad(model, params)
        assert loss == pytest.approx(obj(model), rel=1e-6)
        model.zero_grad()
        total = sum(s * model.compute_loss(b, generator=obj.generator(i))["loss"]
                    for i, (b, s) in enumerate(zip(obj.batches, obj.shares, strict=True)))
        total.backward()
    for k, g in grads.items():
        torch.testing.assert_close(g, dict(model.named_parameters())[k].grad, rtol=1e-5, atol=1e-7)


def test_empty_validation_set_is_refused():
    with pytest.raises(ValueError, match="validation set is empty"):
        ValidationObjective([])
    with pytest.raises(ValueError, match="validation set is empty"):
        ValidationObjective([{"state": torch.zeros(0, 8), "actions": torch.zeros(0, 4, 7)}])


def test_batch_size_reads_the_leading_dimension():
    assert batch_size({"task": ["a", "b"], "x": torch.zeros(2, 3)}) == 2
    assert batch_size({"x": torch.zeros(5, 3)}) == 5
    with pytest.raises(ValueError, match="cannot tell the batch size"):
        batch_size({"x": 3})
