"""wam.core.checkpoint_folder: the folder's files, reading and writing them."""

import json

import pytest
import torch
from safetensors.torch import save_file

from wam.core import checkpoint_folder as checkpoint


def test_write_model_folder_round_trip(tmp_path):
    model = torch.nn.Linear(4, 2)
    checkpoint.write_model_folder(tmp_path / "m", model.state_dict(), {"width": 4}, "test_linear")
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == [checkpoint.WEIGHTS, checkpoint.MODEL_CONFIG]
    assert json.loads((tmp_path / "m" / checkpoint.MODEL_CONFIG).read_text()) == {
        "model_type": "test_linear", "width": 4}
    assert checkpoint.model_type_of(tmp_path / "m") == "test_linear"
    back = checkpoint.load_weights(tmp_path / "m")
    torch.testing.assert_close(back["weight"], model.weight, rtol=0, atol=0)


def test_load_weights_reads_shards_named_by_the_index(tmp_path):
    a, b = torch.arange(6.0).view(2, 3), torch.ones(4, dtype=torch.int64)
    save_file({"a": a}, str(tmp_path / "model-00001-of-00002.safetensors"))
    save_file({"b": b}, str(tmp_path / "model-00002-of-00002.safetensors"))
    index = {"weight_map": {"a": "model-00001-of-00002.safetensors", "b": "model-00002-of-00002.safetensors"}}
    (tmp_path / checkpoint.WEIGHTS_INDEX).write_text(json.dumps(index))
    state = checkpoint.load_weights(tmp_path)
    assert sorted(state) == ["a", "b"] and torch.equal(state["a"], a) and torch.equal(state["b"], b)
    assert checkpoint.has_weights(tmp_path)
    with pytest.raises(FileNotFoundError, match="no model.safetensors"):
        checkpoint.load_weights(tmp_path / "nothing")


def test_bad_folders_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="is not a checkpoint folder: model_config.json is missing"):
        checkpoint.read_model_config(tmp_path)
    (tmp_path / checkpoint.MODEL_CONFIG).write_text("{not json")
    with pytest.raises(ValueError, match=r"model_config\.json: not valid JSON"):
        checkpoint.read_model_config(tmp_path)
    (tmp_path / checkpoint.MODEL_CONFIG).write_text(json.dumps({"model_type": "nobody_knows"}))
    with pytest.raises(ValueError, match="model_type 'nobody_knows'; expected 'test_linear'"):
        checkpoint.read_model_config(tmp_path, "test_linear")
    (tmp_path / checkpoint.MODEL_CONFIG).write_text(json.dumps({"width": 3}))
    with pytest.raises(ValueError, match="no 'model_type'"):
        checkpoint.model_type_of(tmp_path)


def test_list_and_latest_checkpoints(tmp_path):
    for step in (10, 2, 300):
        (tmp_path / checkpoint.checkpoint_name(step)).mkdir()
    (tmp_path / ".checkpoint-400.tmp").mkdir()  # half-written: not listed
    (tmp_path / "checkpoint-x").mkdir()
    assert [s for s, _ in checkpoint.list_checkpoints(tmp_path)] == [2, 10, 300]
    assert checkpoint.latest_checkpoint(tmp_path).name == "checkpoint-300"
    assert checkpoint.checkpoint_step(tmp_path / "checkpoint-10") == 10
    with pytest.raises(ValueError, match="not a checkpoint folder name"):
        checkpoint.checkpoint_step(tmp_path / "checkpoint-x")
    assert checkpoint.list_checkpoints(tmp_path / "missing") == []
