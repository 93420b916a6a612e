"""wam.policies.world_action_model.policy.WAMPolicy: a checkpoint folder as a Policy for wam-eval (stats via
data.normalize)."""

import numpy as np
import pytest
import torch

from data.normalize import normalize, unnormalize
from wam.core.policy_interface import FlowPolicy, Observation, Policy, sample_flow
from wam.core.policy_types import load_checkpoint_policy
from wam.policies.world_action_model.policy import WAMPolicy, check_checkpoint_window
from wam.policies.world_action_model.sampling import ChunkSample, PartialExecutionError
from wam.policies.world_action_model.tiny import write_tiny_checkpoint

pytestmark = pytest.mark.usefixtures("one_thread")


def write_checkpoint(folder, variant="self_feedback"):
    write_tiny_checkpoint(folder, variant=variant)
    return folder


@pytest.fixture
def checkpoint(tmp_path):
    return write_checkpoint(tmp_path)


def observation(step=0):
    rng = np.random.default_rng(step)
    images = {cam: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for cam in ("agentview", "wrist")}
    return Observation(images=images, state=rng.uniform(-0.5, 0.5, 8).astype(np.float32), task="t", step=step)


def test_loads_through_the_checkpoint_dispatch(checkpoint):
    policy = load_checkpoint_policy(checkpoint, device="cpu")
    assert isinstance(policy, WAMPolicy) and isinstance(policy, Policy)
    assert policy.cameras == ("agentview", "wrist") and policy.image_size == (64, 64)
    policy.reset("put the bowl on the plate")
    chunk = policy.infer(observation())
    assert chunk.shape == (6, 7) and chunk.dtype == np.float32 and np.isfinite(chunk).all()
    policy.reset("put the bowl on the plate")
    np.testing.assert_allclose(policy.infer(observation()), chunk, rtol=1e-5, atol=1e-5)  # reset re-seeds


@pytest.mark.parametrize("bounds", [None, (-1.0, 1.0)])
def test_normalises_the_state_and_unnormalises_the_actions(checkpoint, bounds):
    policy = WAMPolicy.from_checkpoint(checkpoint, device="cpu", action_bounds=bounds)
    policy.reset("t")
    seen = {}
    normalized = torch.linspace(-1, 1, 6 * 7).view(1, 6, 7)

    def fake_step(frame, state, step):
        seen["frame"], seen["state"], seen["step"] = frame, state, step
        return ChunkSample(actions=normalized, video=None)

    policy.session.step = fake_step
    obs = observation(3)
    chunk = policy.infer(obs)
    assert seen["step"] == 3  # the observation's control step places it in the context window
    np.testing.assert_allclose(seen["state"][0].numpy(), normalize(obs.state, policy.state_stats), rtol=1e-6)
    raw = unnormalize(normalized[0].numpy(), policy.action_stats)
    if bounds is None:
        np.testing.assert_allclose(chunk, raw, rtol=1e-6)
        assert chunk.min() == pytest.approx(-2.0) and chunk.max() == pytest.approx(4.0)
    else:  # clipped to the controller's bounds; values inside them untouched
        np.testing.assert_allclose(chunk, np.clip(raw, -1.0, 1.0), rtol=1e-6)
        assert chunk.min() == -1.0 and chunk.max() == 1.0 and (np.abs(raw) < 1).any()
    frame = seen["frame"][0]  # (3, 64, 128) in [-1, 1]: agentview left, wrist right
    left = ((frame[:, :, :64] + 1) * 127.5).round().byte().permute(1, 2, 0).numpy()
    right = ((frame[:, :, 64:] + 1) * 127.5).round().byte().permute(1, 2, 0).numpy()
    assert np.array_equal(left, obs.images["agentview"]) and np.array_equal(right, obs.images["wrist"])


def test_bad_observations(checkpoint):
    policy = WAMPolicy.from_checkpoint(checkpoint, device="cpu")
    policy.reset("t")
    obs = observation()
    with pytest.raises(KeyError, match="lacks 'wrist'"):
        policy.infer(Observation(images={"agentview": obs.images["agentview"]}, state=obs.state, task="t"))
    with pytest.raises(ValueError, match=r"Observation.state has shape \(7,\); expected \(8,\)"):
        policy.infer(Observation(images=obs.images, state=obs.state[:7], task="t"))
    big = {k: np.repeat(np.repeat(v, 2, 0), 2, 1) for k, v in obs.images.items()}  # 128 x 128: resized
    assert policy.side_by_side(big).shape == (64, 128, 3)


@pytest.mark.parametrize("variant", ["action_only", "alignment", "joint", "self_feedback"])
def test_infer_equals_sample_flow_of_the_flow_sampler(tmp_path, variant):
    """The FlowPolicy contract, over several control steps (context window, fed-back block)."""
    folder = write_checkpoint(tmp_path, variant)
    a, b = (WAMPolicy.from_checkpoint(folder, device="cpu", steps=3) for _ in range(2))
    assert (
        isinstance(a, FlowPolicy)
        and a.horizon == 6
        and a.requires_whole_chunks == (variant == "self_feedback")
    )
    a.reset("put the bowl on the plate")
    b.reset("put the bowl on the plate")
    for i in range(3):
        obs = observation(i)
        obs.step = 6 * i
        ref = a.infer(obs)
        sampler = b.flow_sampler(obs)
        assert (sampler.horizon, sampler.action_dim, sampler.steps) == (6, 7, 3)
        assert sampler.noise().shape == (6, 7) and sampler.time_grid().shape == (4,)
        got = sample_flow(sampler)
        np.testing.assert_array_equal(got, ref)
        assert got.dtype == np.float32 and got.shape == (6, 7)


def test_flow_sampler_is_differentiable_and_round_trips_the_normalisation(checkpoint):
    policy = WAMPolicy.from_checkpoint(checkpoint, device="cpu", steps=2, action_bounds=None)
    policy.reset("t")
    sampler = policy.flow_sampler(observation())
    x = sampler.noise().requires_grad_(True)
    v = sampler.velocity(x, float(sampler.time_grid()[0]))
    assert v.shape == (6, 7)
    (g,) = torch.autograd.grad(v.square().sum(), x)
    assert bool(g.abs().sum() > 0)
    actions = np.random.default_rng(0).uniform(-2.0, 4.0, (6, 7)).astype(np.float32)
    np.testing.assert_allclose(sampler.unnormalize(sampler.normalize(actions)), actions, rtol=1e-5, atol=1e-5)


def test_self_feedback_policy_detects_partial_execution(checkpoint):
    policy = WAMPolicy.from_checkpoint(checkpoint, device="cpu", steps=1)
    assert policy.requires_whole_chunks
    policy.reset("t")
    for step in (0, 6):
        obs = observation(step)
        obs.step = step
        policy.infer(obs)
    obs = observation(8)
    obs.step = 8  # only 2 of the 6 actions ran
    with pytest.raises(PartialExecutionError, match="queried at control step 8"):
        policy.infer(obs)


def test_the_feedback_option_of_a_spec_builds_the_ablation_and_refuses_other_variants(tmp_path):
    """``--policy 'CKPT?feedback=still'``: a loader option through the eval runner's spec."""
    from eval.policy_specs import check_policy_spec, load_policy

    sf = write_checkpoint(tmp_path / "sf")
    assert check_policy_spec(f"{sf}?feedback=still&seed=3") == f"{sf.resolve()}?feedback=still&seed=3"
    policy = load_policy(f"{sf}?feedback=still&seed=3")
    assert isinstance(policy, WAMPolicy) and policy.session.feedback_mode == "still"
    assert policy.session.seed == 3 and policy.new_session().session.feedback_mode == "still"
    joint = write_checkpoint(tmp_path / "joint", "joint")
    with pytest.raises(ValueError, match="self_feedback is false"):
        load_policy(f"{joint}?feedback=still")
    with pytest.raises(ValueError, match=r"takes no option\(s\) \['feedbak'\]; it takes \[.*'feedback'"):
        check_policy_spec(f"{sf}?feedbak=still")
    with pytest.raises(ValueError, match=r"option seed='x': expected int"):
        check_policy_spec(f"{sf}?seed=x")


def test_a_checkpoint_whose_window_differs_from_its_recipe_is_refused(tmp_path):
    import json

    folder = write_checkpoint(tmp_path, "joint")  # window 2
    assert check_checkpoint_window(folder) == 2
    (folder / "config.json").write_text(json.dumps({"task": "world_action_model", "model": {"window": 2}}))
    assert check_checkpoint_window(folder, 2) == 2
    with pytest.raises(ValueError, match="trained with window=2, but window=3 was asked for"):
        WAMPolicy.from_checkpoint(folder, device="cpu", window=3)
    (folder / "config.json").write_text(json.dumps({"task": "world_action_model", "model": {"window": 4}}))
    with pytest.raises(
        ValueError, match=r"config.json: model.window=4 differs from .*model_config.json's window=2"
    ):
        load_checkpoint_policy(folder, device="cpu")
