"""Training-time RTC in the world-action model: the first block's committed prefix clean at tau = 1 per
action token and out of the loss; sampling that continues a committed prefix."""

import numpy as np
import pytest
import torch
from _wam_helpers import gen, tiny_config, tiny_model

from wam.core.execution import check_execution, make_execution
from wam.policies.world_action_model import make_example_batch
from wam.policies.world_action_model.model import WorldActionModel
from wam.policies.world_action_model.policy import WAMPolicy
from wam.policies.world_action_model.tiny import tiny_observation, tiny_stats

pytestmark = pytest.mark.usefixtures("one_thread")


def test_per_step_times_equal_per_block_times_when_they_agree():
    model = tiny_model("joint", seed=1).eval()
    cfg = model.config
    tau = torch.tensor([[0.2, 0.5, 0.7], [0.9, 0.1, 0.4]])
    x = torch.randn(2, cfg.n_blocks, cfg.action_horizon, cfg.action_dim, generator=gen(2))
    enc = model.action_encoder
    per_step = tau[..., None].expand(2, cfg.n_blocks, cfg.action_horizon)
    torch.testing.assert_close(enc(x, tau), enc(x, per_step))
    changed = per_step.clone()
    changed[:, 0, :2] = 1.0
    assert not torch.allclose(enc(x, tau), enc(x, changed))


def test_the_first_blocks_prefix_is_clean_at_tau_one_and_out_of_the_loss():
    model = tiny_model("joint", rtc_max_delay=4)
    cfg = model.config
    batch = make_example_batch(cfg, 64, with_latents=True)
    seen = {}
    model.action_encoder.register_forward_hook(
        lambda m, i, o: seen.update(x=i[0].detach(), tau=i[1].detach())
    )

    def keep(m, i, o):
        if o.requires_grad:  # the training forward (frozen encoders run without gradients)
            o.retain_grad()
            seen["out"] = o

    model.action_decoder.register_forward_hook(keep)
    model.compute_loss(batch, generator=gen(1))["loss"].backward()
    x, tau, actions = seen["x"], seen["tau"], batch["actions"].to(seen["x"].dtype)
    assert tau.shape == (64, cfg.n_blocks, cfg.action_horizon)
    clean = (x[:, 0] == actions[:, 0]).all(-1)
    d = clean.int().cumprod(1).sum(1)
    assert set(d.tolist()) == set(range(5))  # every delay 0..4 drawn
    prefix = torch.arange(cfg.action_horizon)[None] < d[:, None]
    assert torch.equal(clean, prefix) and (tau[:, 0][prefix] == 1).all() and (tau[:, 0][~prefix] < 1).all()
    assert (tau[:, 1:] < 1).all()  # later blocks are untouched
    grad = seen["out"].grad.reshape(64, cfg.n_blocks, cfg.action_horizon, -1)
    assert (grad[:, 0][prefix] == 0).all() and (grad[:, 0][~prefix] != 0).any(-1).all()
    with torch.no_grad():  # reproducible from the generator
        a = model.compute_loss(batch, generator=gen(3))["loss"]
        b = model.compute_loss(batch, generator=gen(3))["loss"]
    assert torch.equal(a, b)


def test_a_wam_checkpoint_trained_with_prefixes_continues_them(tmp_path):
    from data.normalize import save_stats
    from wam.core.checkpoint_folder import NORM_STATS

    torch.manual_seed(0)
    cfg = tiny_config("joint", rtc_max_delay=3)
    WorldActionModel(cfg).save_pretrained(tmp_path)
    save_stats(tiny_stats(), tmp_path / NORM_STATS)
    policy = WAMPolicy.from_checkpoint(tmp_path)
    assert policy.trained_max_delay == 3
    check_execution(make_execution("rtc_trained:execute=3"), policy, 2)
    policy.reset("put the bowl on the plate")
    obs = tiny_observation(cfg)
    committed = np.full((2, 7), 0.5, np.float32)
    chunk = policy.infer_prefixed(obs, committed)
    assert chunk.shape == (cfg.action_horizon, 7)
    np.testing.assert_array_equal(chunk[:2], committed)
    assert policy.last_sample is not None and policy.last_sample.video is not None
    with pytest.raises(ValueError, match="prefixes of at most rtc_max_delay=3"):
        policy.infer_prefixed(obs, np.zeros((4, 7), np.float32))
    with pytest.raises(ValueError, match="a self-feedback model runs whole chunks only"):
        tiny_config("self_feedback", rtc_max_delay=2)
