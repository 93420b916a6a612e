"""wam.models.policy.WAMPolicy: a checkpoint folder as a Policy for wam-eval (stats via data.normalize)."""

import numpy as np
import pytest
import torch
from _model_helpers import tiny_model

from data.normalize import FeatureStats, normalize, save_stats, unnormalize
from wam.models.policy import WAMPolicy
from wam.models.sampling import ChunkSample
from wam.policy import Observation, Policy, load_checkpoint_policy


def stats(dim, lo, hi):
    lo, hi = np.full(dim, lo, float), np.full(dim, hi, float)
    return FeatureStats(mean=(lo + hi) / 2, std=hi - lo, min=lo, max=hi, q01=lo, q99=hi, count=10)


@pytest.fixture
def checkpoint(tmp_path):
    tiny_model("self_feedback").save_pretrained(tmp_path)
    save_stats(
        {"observation.state": stats(8, -0.5, 0.5), "action": stats(7, -2.0, 4.0)},
        tmp_path / "norm_stats.json",
    )
    return tmp_path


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

    def fake_step(frame, state):
        seen["frame"], seen["state"] = frame, state
        return ChunkSample(actions=normalized, video=None)

    policy.session.step = fake_step
    obs = observation(3)
    chunk = policy.infer(obs)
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
