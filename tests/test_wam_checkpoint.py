"""WorldActionModel.save_pretrained / from_pretrained: the checkpoint folder contract."""

import json

import pytest
import torch
from _wam_helpers import gen, tiny_model

from wam.policies.world_action_model import WorldActionModel, make_example_batch
from wam.policies.world_action_model.sampling import ClosedLoopSession


def test_round_trip(tmp_path):
    model = tiny_model("self_feedback", seed=3, window=2)
    model.save_pretrained(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.safetensors", "model_config.json"]
    cfg = json.loads((tmp_path / "model_config.json").read_text())
    assert cfg["model_type"] == "world_action_model" and cfg["self_feedback"] is True and cfg["window"] == 2
    loaded = WorldActionModel.from_pretrained(tmp_path)
    assert loaded.config == model.config
    ref, got = model.state_dict(), loaded.state_dict()
    assert ref.keys() == got.keys() and all(torch.equal(ref[k], got[k]) for k in ref)
    batch = make_example_batch(model.config, 2)
    with torch.no_grad():
        a, b = model.compute_loss(batch, generator=gen(1)), loaded.compute_loss(batch, generator=gen(1))
    assert all(torch.equal(a[k], b[k]) for k in a)
    sa, sb = ClosedLoopSession(model.eval(), steps=2), ClosedLoopSession(loaded.eval(), steps=2)
    sa.reset("t"), sb.reset("t")
    f = torch.zeros(1, 3, 64, 128)
    torch.testing.assert_close(sa.step(f, torch.zeros(1, 8)).actions, sb.step(f, torch.zeros(1, 8)).actions)


def test_frozen_video_head_stays_frozen_after_loading(tmp_path):
    tiny_model("action_only").save_pretrained(tmp_path)
    loaded = WorldActionModel.from_pretrained(tmp_path)
    assert not loaded.backbone.proj_out.weight.requires_grad
    assert loaded.state_encoder.net[0].weight.requires_grad


def test_bad_folders(tmp_path):
    with pytest.raises(FileNotFoundError, match="model_config.json"):
        WorldActionModel.from_pretrained(tmp_path)
    model = tiny_model("joint")
    model.save_pretrained(tmp_path)
    cfg = json.loads((tmp_path / "model_config.json").read_text())
    (tmp_path / "model_config.json").write_text(json.dumps({**cfg, "model_type": "act"}))
    with pytest.raises(ValueError, match="model_type 'act'"):
        WorldActionModel.from_pretrained(tmp_path)
    (tmp_path / "model_config.json").write_text(json.dumps({**cfg, "num_layers": 3}))
    with pytest.raises(ValueError, match=r"model_config.json: unknown key 'num_layers'"):
        WorldActionModel.from_pretrained(tmp_path)
    other = tiny_model("joint", action_horizon=8)  # same config file, other weights' shapes
    other.save_pretrained(tmp_path)
    (tmp_path / "model_config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match=r"model.safetensors: the tensors do not fit .* of another shape"):
        WorldActionModel.from_pretrained(tmp_path)
