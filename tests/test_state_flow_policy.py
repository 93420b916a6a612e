"""The privileged-state flow policy without the simulator: config, features, model, checkpoint, sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _state_flow_helpers import OBJECTS, TASK, feature_stats, model_batch, observation, small_config, stats

from data.features import STATE, pack_environment_state, unpack_environment_state
from wam.core.policy_interface import ENV_STATE_FIELDS, FlowPolicy, sample_flow
from wam.core.rotation import axis_angle_to_matrix
from wam.policies.privileged_state import (
    Featurizer,
    instruction_words,
    object_rotations,
    rotation_6d,
)
from wam.policies.state_flow_policy.config import StateFlowConfig
from wam.policies.state_flow_policy.model import StateFlowModel
from wam.policies.state_flow_policy.policy import StateFlowPolicy


def test_config_vocabulary_and_named_errors():
    cfg = small_config()
    assert cfg.objects == tuple(sorted(OBJECTS))
    assert cfg.words[0] == "<unk>" and set(instruction_words(TASK)) <= set(cfg.words)
    assert cfg.word_ids("put the mug on the plate")[2] == 0  # unknown word -> <unk>
    with pytest.raises(ValueError, match="differ from the checkpoint's"):
        cfg.object_ids(["bowl_1", "mug_9"])
    with pytest.raises(ValueError, match="not one this checkpoint was trained on"):
        cfg.check_instruction("open the drawer")
    with pytest.raises(ValueError, match="multiple of action_patch"):
        StateFlowConfig(horizon=10, action_patch=4)
    with pytest.raises(ValueError, match="no vocabulary"):
        StateFlowModel(StateFlowConfig())
    from wam.core.schema import from_dict, to_dict

    assert from_dict(StateFlowConfig, to_dict(cfg)) == cfg


def test_rotations_match_known_matrices():
    # a quarter turn about z, as a w-first quaternion and as an axis-angle vector
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    q = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(object_rotations(q), rz, atol=1e-12)
    np.testing.assert_allclose(object_rotations(np.zeros(4)), np.eye(3))  # an absent object's padding
    np.testing.assert_allclose(axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2])), rz, atol=1e-12)
    # axis-angle near a half turn flips sign (pi - e vs -(pi - e) about x) but the 6D feature is continuous
    a, b = rotation_6d(axis_angle_to_matrix(np.array([[np.pi - 1e-4, 0, 0], [-(np.pi - 1e-4), 0, 0]])))
    assert np.abs(a - b).max() < 1e-3


def test_environment_state_slots_round_trip():
    rows = np.arange(3 * len(ENV_STATE_FIELDS), dtype=np.float32).reshape(3, -1)
    flat = pack_environment_state(rows)
    assert flat.shape == (16 * len(ENV_STATE_FIELDS),) and not flat[3 * len(ENV_STATE_FIELDS) :].any()
    np.testing.assert_array_equal(unpack_environment_state(flat, 3), rows)
    with pytest.raises(ValueError, match="expected"):
        pack_environment_state(np.zeros((17, len(ENV_STATE_FIELDS))))


def test_featurizer_relative_positions():
    feat = Featurizer(stats())
    obs = observation(np.random.default_rng(0))
    x = feat.objects(obs.environment_state, obs.state)
    assert x.shape == (3, 15)
    np.testing.assert_allclose(x[:, :3], (obs.environment_state[:, :3] - obs.state[:3]) / 0.1, rtol=1e-5)
    assert feat.robot(obs.state).shape == (11,)


def _batch(cfg, n, rng):
    obs = [observation(rng) for _ in range(n)]
    # a target that depends on the observation: the chunk moves toward object 0
    target = np.stack(
        [
            np.tile(np.clip((o.environment_state[0, :3] - o.state[:3]) * 5, -1, 1), (cfg.horizon, 1))
            for o in obs
        ]
    )
    actions = np.concatenate([target, np.ones((n, cfg.horizon, 4))], axis=-1).astype(np.float32)
    return model_batch(cfg, obs, actions)


def test_loss_masks_padded_steps_and_falls():
    torch.manual_seed(0)
    cfg = small_config()
    model = StateFlowModel(cfg)
    batch = _batch(cfg, 64, np.random.default_rng(1))
    # padded steps are out of the loss: changing their targets changes nothing
    batch["action_mask"][:, 5:] = False
    torch.manual_seed(3)
    a = model.compute_loss(batch)["loss"]
    changed = dict(batch, actions=batch["actions"].clone())
    changed["actions"][:, 5:] += 10.0
    torch.manual_seed(3)
    assert torch.equal(a, model.compute_loss(changed)["loss"])
    batch["action_mask"][:] = True
    opt = torch.optim.AdamW(model.parameters(), 3e-3)
    first = None
    for _ in range(150):
        loss = model.compute_loss(batch)["loss"]
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.4 * first


def test_checkpoint_round_trip_and_deterministic_sampling(tmp_path):
    torch.manual_seed(0)
    cfg = small_config()
    model = StateFlowModel(cfg)
    with torch.no_grad():  # non-zero head so samples depend on the weights
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    model.save_pretrained(tmp_path)
    loaded = StateFlowModel.from_pretrained(tmp_path)
    for (k, a), b in zip(model.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    rng = np.random.default_rng(2)
    obs = observation(rng)
    policy = StateFlowPolicy(loaded, stats(), seed=5)
    assert isinstance(policy, FlowPolicy)
    policy.reset(TASK)
    first = policy.infer(obs)
    second = policy.infer(obs)
    assert first.shape == (cfg.horizon, 7) and np.abs(first).max() <= 1.0
    assert not np.array_equal(first, second)  # fresh noise per query
    policy.reset(TASK)  # the same seed replays the same chunks
    np.testing.assert_array_equal(policy.infer(obs), first)
    other = StateFlowPolicy(loaded, stats(), seed=6)
    other.reset(TASK)
    assert not np.array_equal(other.infer(obs), first)
    # infer is the plain Euler integration of the exposed velocity function
    policy.reset(TASK)
    np.testing.assert_allclose(sample_flow(policy.flow_sampler(obs)), first, atol=1e-6)


def test_policy_bad_input():
    policy = StateFlowPolicy(StateFlowModel(small_config()), stats())
    with pytest.raises(ValueError, match="not one this checkpoint was trained on"):
        policy.reset("turn on the stove")
    policy.reset(TASK)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="differ from the checkpoint's"):
        policy.infer(observation(rng, objects=["bowl_1", "plate_1", "microwave_1"]))
    blind = observation(rng)
    blind.environment_state = None
    with pytest.raises(ValueError, match="needs obs.environment_state"):
        policy.infer(blind)
    with pytest.raises(KeyError, match="lack"):
        StateFlowPolicy(StateFlowModel(small_config()), {STATE: feature_stats(8)})


def test_goal_progress_adds_one_token_and_the_policy_requires_it(tmp_path):
    from data.normalize import save_stats
    from wam.policies.state_flow_policy.model import StateFlowModel
    from wam.policies.state_flow_policy.policy import StateFlowPolicy

    cfg = small_config(goal_progress=True)
    model = StateFlowModel(cfg)
    model.save_pretrained(tmp_path)
    save_stats(stats(), tmp_path / "norm_stats.json")
    policy = StateFlowPolicy.from_checkpoint(tmp_path)
    assert policy.goal_progress is True
    policy.reset(TASK)
    obs = observation(np.random.default_rng(0))
    with pytest.raises(ValueError, match="reads goal progress .* and the observation has none"):
        policy.infer(obs)
    obs.goal_progress = np.array([0.5], np.float32)
    ctx = model.encode(policy.batch(obs))
    assert ctx.tokens.shape[1] == 3 + len(OBJECTS)  # instruction, robot, goal progress, objects
    obs_done = observation(np.random.default_rng(0))
    obs_done.goal_progress = np.array([1.0], np.float32)
    done = model.encode(policy.batch(obs_done))
    assert not torch.allclose(ctx.tokens[:, 1], done.tokens[:, 1])  # the progress reaches the robot token
    assert policy.infer(obs).shape == (8, 7)


def test_sampling_reuses_the_context_keys_and_time_terms_and_gives_the_same_velocity():
    """Without gradients the expert reuses the context's cross-attention keys and each time's adaLN terms;
    the velocity equals the one computed afresh (with gradients on), also after the weights change."""
    torch.manual_seed(0)
    model = StateFlowModel(small_config()).eval()
    for p in model.parameters():  # adaLN-Zero starts at zero: give every term a value
        torch.nn.init.normal_(p, std=0.1)
    rng = np.random.default_rng(0)
    batch = model_batch(model.config, [observation(rng) for _ in range(3)], np.zeros((3, 8, 7), np.float32))
    x = torch.randn(3, 8, 7)

    def velocity(tau: float, reuse: bool, ctx=None) -> torch.Tensor:
        with torch.set_grad_enabled(not reuse):
            ctx = ctx if ctx is not None else model.encode(batch)
            return model.velocity(x, tau, ctx).detach(), ctx

    ctx = None
    for tau in (0.0, 0.3, 0.3, 0.9):
        cached, ctx = velocity(tau, True, ctx)
        fresh, _ = velocity(tau, False)
        torch.testing.assert_close(cached, fresh, rtol=1e-5, atol=1e-6)
    assert ctx.cross_kv is not None and len(ctx.cross_kv) == len(model.expert)
    with torch.no_grad():  # a weight update (in place, as an optimizer step) invalidates the cached terms
        model.time_mlp[0].weight.mul_(2.0)
    cached, _ = velocity(0.3, True)
    fresh, _ = velocity(0.3, False)
    torch.testing.assert_close(cached, fresh, rtol=1e-5, atol=1e-6)
