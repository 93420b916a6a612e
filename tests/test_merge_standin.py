"""The merge tests' stand-in model (tests/_merge_helpers.py) behaves as the checkpoint contract says."""

import json

import numpy as np
import torch
from _merge_helpers import TinyFlowPolicy, as_batches, task_data


def test_standin_round_trip_and_deterministic_loss(tmp_path):
    m = TinyFlowPolicy()
    m.save_pretrained(tmp_path / "m")
    back = TinyFlowPolicy.from_pretrained(tmp_path / "m")
    batch = as_batches(task_data(0, 16), 16)[0]
    a = back.compute_loss(batch, generator=torch.Generator().manual_seed(5))["loss"]
    b = m.compute_loss(batch, generator=torch.Generator().manual_seed(5))["loss"]
    c = m.compute_loss(batch, generator=torch.Generator().manual_seed(6))["loss"]
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert json.loads((tmp_path / "m" / "model_config.json").read_text())["model_type"] == "merge_test_mlp"
    np.testing.assert_array_equal(back.embed.weight.numpy(), m.embed.weight.numpy())
