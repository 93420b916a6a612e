"""wam.core.policy_types: the registry, and the contract every registered policy type keeps.

The contract tests are parametrised over the registry itself, so a new type is tested by being
registered: its import strings resolve, its tiny checkpoint round-trips through a checkpoint folder
(weights and config bit for bit), its config round-trips through the schema, and, for a policy, the
loaded policy answers an observation with a finite ``(H, 7)`` chunk, reproducibly after ``reset``, and
``infer == sample_flow(flow_sampler)`` where it exposes a velocity function.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from wam.core import checkpoint_folder as folder_io
from wam.core import policy_types as pt
from wam.core.policy_interface import FlowPolicy, Observation, Policy, sample_flow
from wam.core.pretrained import PretrainedModel, WeightsMismatch
from wam.core.resolve import resolve
from wam.core.schema import from_dict, to_dict
from wam.training.task import Task

pytestmark = pytest.mark.usefixtures("one_thread")

INSTALLED = sorted(pt.policy_types())


# ---------------------------------------------------------------------------------------- a run-time type
@dataclass(frozen=True)
class _LinearConfig:
    width: int = 3


class _Linear(PretrainedModel, torch.nn.Module):
    model_type = "test_linear"
    config_class = _LinearConfig

    def __init__(self, config: _LinearConfig):
        super().__init__()
        self.config = config
        self.lin = torch.nn.Linear(config.width, 2)


def _policy(folder, horizon: int = 3, scale: float | None = None, mode: str = "a"):
    return {"folder": folder, "horizon": horizon, "scale": scale, "mode": mode}


TEST_TYPE = pt.PolicyType("test_linear", model=f"{__name__}:_Linear", policy=f"{__name__}:_policy")


@pytest.fixture
def registered():
    pt.register_policy_type(TEST_TYPE)
    yield
    pt.unregister_policy_type("test_linear")


def test_the_installed_types_are_registered_through_the_entry_points():
    assert {"world_action_model", "state_flow_policy", "stage_advantage_estimator"} <= set(INSTALLED)
    for name, entry in pt.policy_types().items():
        assert entry.name == name


def test_a_run_time_type_loads_its_model_and_its_policy_with_parsed_options(tmp_path, registered):
    model = _Linear(_LinearConfig(width=4))
    model.save_pretrained(tmp_path)
    raw = json.loads((tmp_path / folder_io.MODEL_CONFIG).read_text())
    assert raw == {"model_type": "test_linear", "config_version": 1, "width": 4}
    back = pt.load_model(tmp_path)
    assert isinstance(back, _Linear) and back.config == _LinearConfig(4) and not back.training
    torch.testing.assert_close(back.lin.weight, model.lin.weight, rtol=0, atol=0)
    policy = pt.load_checkpoint_policy(tmp_path, horizon="5", scale="none", mode="b")
    assert policy == {"folder": tmp_path, "horizon": 5, "scale": None, "mode": "b"}
    assert pt.load_checkpoint_policy(tmp_path, scale="0.5")["scale"] == 0.5
    takes = r"takes no option\(s\) \['horizn'\]; it takes \['horizon', 'mode', 'scale'\]"
    with pytest.raises(pt.PolicyTypeError, match=takes):
        pt.load_checkpoint_policy(tmp_path, horizn="5")
    with pytest.raises(pt.PolicyTypeError, match=r"option horizon='five': expected int"):
        pt.load_checkpoint_policy(tmp_path, horizon="five")


def test_unknown_types_conflicts_and_non_policies_are_named(tmp_path, registered):
    pt.register_policy_type(TEST_TYPE)  # the same registration again is fine
    with pytest.raises(pt.PolicyTypeError, match="already registered"):
        pt.register_policy_type(pt.PolicyType("test_linear", model="elsewhere:Model"))
    (tmp_path / folder_io.MODEL_CONFIG).write_text(json.dumps({"model_type": "nobody_knows"}))
    unknown = r"model_config.json: unknown policy type 'nobody_knows'; registered: \[.*'test_linear'.*pyproj"
    with pytest.raises(pt.PolicyTypeError, match=unknown):
        pt.load_model(tmp_path)
    with pytest.raises(pt.PolicyTypeError, match="expected a Python identifier"):
        pt.PolicyType("no spaces please", model="m:C")
    write = resolve(pt.get_policy_type("stage_advantage_estimator").tiny_checkpoint)
    write(tmp_path / "est")
    with pytest.raises(pt.PolicyTypeError, match="'stage_advantage_estimator' is not a policy"):
        pt.load_checkpoint_policy(tmp_path / "est")


def test_a_config_of_the_wrong_type_or_with_a_bad_field_is_named(tmp_path, registered):
    _Linear(_LinearConfig()).save_pretrained(tmp_path)
    path = tmp_path / folder_io.MODEL_CONFIG
    path.write_text(json.dumps({"model_type": "test_linear", "width": "3"}))
    with pytest.raises(ValueError, match=r"model_config.json: width must be an integer, got '3'"):
        pt.load_model(tmp_path)
    path.write_text(json.dumps({"model_type": "test_linear", "width": 3, "depth": 2}))
    with pytest.raises(ValueError, match=r"model_config.json: unknown key 'depth'"):
        pt.load_model(tmp_path)
    path.write_text(json.dumps({"model_type": "test_linear", "width": 5}))
    mismatch = (r"model.safetensors: the tensors do not fit the _Linear that model_config.json builds: "
                r"0 missing .* 1 of another shape \(e.g. lin.weight: \(2, 3\) in")
    with pytest.raises(WeightsMismatch, match=mismatch):
        pt.load_model(tmp_path)


# ---------------------------------------------------------------------------------------- the contract
@pytest.mark.parametrize("name", INSTALLED)
def test_every_import_string_of_a_registration_resolves(name):
    entry = pt.get_policy_type(name)
    model_cls = entry.model_class()
    assert issubclass(model_cls, PretrainedModel) and model_cls.model_type == name
    if entry.task is not None:
        task = entry.task_class()
        assert issubclass(task, Task) and task.name == name
        assert issubclass(task.ModelConfig, model_cls.config_class)
    if entry.policy is not None:
        assert callable(entry.policy_loader())
    assert entry.tiny_checkpoint is not None, f"{name}: register a tiny_checkpoint for the contract tests"


@pytest.mark.parametrize("name", INSTALLED)
def test_the_tiny_checkpoint_round_trips_through_a_checkpoint_folder(name, tmp_path):
    entry = pt.get_policy_type(name)
    resolve(entry.tiny_checkpoint)(tmp_path / "a")
    model = pt.load_model(tmp_path / "a")
    assert isinstance(model, entry.model_class()) and not model.training
    assert from_dict(type(model.config), to_dict(model.config)) == model.config
    model.save_pretrained(tmp_path / "b")
    raw_a, raw_b = (json.loads((tmp_path / d / folder_io.MODEL_CONFIG).read_text()) for d in "ab")
    assert raw_a == raw_b and raw_a["model_type"] == name
    a, b = folder_io.load_weights(tmp_path / "a"), folder_io.load_weights(tmp_path / "b")
    assert sorted(a) == sorted(b) and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("name", [n for n in INSTALLED if pt.get_policy_type(n).policy is not None])
def test_a_registered_policy_answers_reproducibly_and_its_flow_matches_infer(name, tmp_path):
    obs = resolve(pt.get_policy_type(name).tiny_checkpoint)(tmp_path)
    assert isinstance(obs, Observation), f"{name}: tiny_checkpoint returns an observation its policy takes"
    policy = pt.load_checkpoint_policy(tmp_path)
    assert isinstance(policy, Policy)
    policy.reset(obs.task)
    chunk = policy.infer(obs)
    horizon = getattr(policy, "horizon", chunk.shape[0])
    assert chunk.shape == (horizon, 7) and chunk.dtype == np.float32 and np.isfinite(chunk).all()
    policy.reset(obs.task)
    np.testing.assert_array_equal(policy.infer(obs), chunk)  # reset re-seeds: an episode reproduces
    if isinstance(policy, FlowPolicy):
        policy.reset(obs.task)
        np.testing.assert_array_equal(sample_flow(policy.flow_sampler(obs)), chunk)
