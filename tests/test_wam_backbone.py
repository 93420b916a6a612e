"""wam.policies.world_action_model.backbone: our sequence forward over diffusers' Wan blocks reproduces the
stock model, honours
the mask and the KV prefix; the 5B config builds on the meta device with the published parameter count."""

import pytest
import torch
from diffusers import WanTransformer3DModel

from wam.policies.world_action_model import WorldActionModel
from wam.policies.world_action_model import backbone as bb
from wam.policies.world_action_model.config import WAN22_TI2V_5B_TRANSFORMER

TINY_WAN = dict(
    patch_size=(1, 2, 2),
    num_attention_heads=2,
    attention_head_dim=24,
    in_channels=8,
    out_channels=8,
    text_dim=16,
    freq_dim=32,
    ffn_dim=64,
    num_layers=2,
    cross_attn_norm=True,
)


@pytest.fixture(scope="module")
def wan():
    torch.manual_seed(0)
    return WanTransformer3DModel(**TINY_WAN).eval()


def grid_positions(frames, gh, gw):
    f = torch.arange(frames).repeat_interleave(gh * gw)
    r = torch.arange(gh).repeat_interleave(gw).repeat(frames)
    c = torch.arange(gw).repeat(gh * frames)
    return f, r, c


def sequence_forward(wan, latents, timestep, text, mask=None):
    b, _, frames, h, w = latents.shape
    grid = (h // 2, w // 2)
    rope = bb.rope_for_positions(wan, *grid_positions(frames, *grid))
    temb, temb6 = bb.time_embedding(wan, timestep, text.dtype)
    kv = bb.all_text_keys_values(wan, bb.embed_text(wan, text))
    x, _ = bb.run_blocks(wan, bb.patchify(wan, latents), temb6, rope, mask, kv)
    return bb.unpatchify(wan, wan.proj_out(bb.output_features(wan, x, temb)), frames, grid)


@torch.no_grad()
def test_sequence_forward_equals_the_stock_model_with_per_token_timesteps(wan):
    g = torch.Generator().manual_seed(1)
    latents, text = torch.randn(2, 8, 3, 4, 6, generator=g), torch.randn(2, 5, 16, generator=g)
    s = 3 * 2 * 3
    timestep = torch.rand(2, s, generator=g) * 1000
    timestep[:, :6] = 0.0  # a clean first frame, as Wan2.2 TI2V conditions
    ref = wan(latents, timestep, text).sample
    assert torch.equal(sequence_forward(wan, latents, timestep, text), ref)
    full = torch.ones(s, s, dtype=torch.bool)
    torch.testing.assert_close(sequence_forward(wan, latents, timestep, text, full), ref, atol=1e-6, rtol=0)


@torch.no_grad()
def test_block_forward_equals_the_stock_block(wan):
    g = torch.Generator().manual_seed(2)
    block = wan.blocks[0]
    x, text = torch.randn(2, 12, 48, generator=g), torch.randn(2, 5, 48, generator=g)
    temb6 = torch.randn(2, 12, 6, 48, generator=g)
    rope = bb.rope_for_positions(wan, *grid_positions(2, 2, 3))
    stock_rope = wan.rope(torch.zeros(1, 8, 2, 4, 6))
    ref = block(x, text, temb6, stock_rope)
    ours, _ = bb.block_forward(block, x, temb6, rope, None, bb.text_keys_values(block.attn2, text))
    assert torch.equal(ours, ref)


@torch.no_grad()
def test_a_masked_key_has_no_influence(wan):
    g = torch.Generator().manual_seed(3)
    latents, text = torch.randn(1, 8, 2, 4, 6, generator=g), torch.randn(1, 5, 16, generator=g)
    s = 12
    timestep = torch.full((1, s), 500.0)
    mask = torch.ones(s, s, dtype=torch.bool)
    mask[:6, 6:] = False  # frame 0 does not see frame 1
    out = sequence_forward(wan, latents, timestep, text, mask)
    changed = latents.clone()
    changed[:, :, 1] += 1.0
    out2 = sequence_forward(wan, changed, timestep, text, mask)
    assert torch.equal(out[:, :, 0], out2[:, :, 0])
    assert not torch.allclose(out[:, :, 1], out2[:, :, 1])


@torch.no_grad()
def test_cached_prefix_equals_the_full_sequence(wan):
    g = torch.Generator().manual_seed(4)
    x, text = torch.randn(2, 20, 48, generator=g), torch.randn(2, 5, 16, generator=g)
    f = torch.randint(0, 4, (20,), generator=g)
    rope = bb.rope_for_positions(wan, f, torch.zeros(20, dtype=torch.long), torch.zeros(20, dtype=torch.long))
    mask = torch.rand(20, 20, generator=g) > 0.5
    mask[:, 0] = True
    mask[:8, 8:] = False  # a closed prefix of 8 tokens
    t = torch.cat([torch.zeros(2, 8), torch.full((2, 12), 700.0)], dim=1)
    _, temb6 = bb.time_embedding(wan, t, x.dtype)
    kv = bb.all_text_keys_values(wan, bb.embed_text(wan, text))
    full, _ = bb.run_blocks(wan, x, temb6, rope, mask, kv)
    pre_rope = bb.Rope(rope.cos[:, :8], rope.sin[:, :8])
    _, prefix = bb.run_blocks(wan, x[:, :8], temb6[:, :8], pre_rope, mask[:8, :8], kv)
    rest, _ = bb.run_blocks(
        wan, x[:, 8:], temb6[:, 8:], bb.Rope(rope.cos[:, 8:], rope.sin[:, 8:]), mask[8:], kv, prefix
    )
    torch.testing.assert_close(rest, full[:, 8:], atol=1e-5, rtol=1e-5)


def test_rope_positions_are_checked(wan):
    with pytest.raises(ValueError, match="RoPE frame positions"):
        bb.rope_for_positions(wan, torch.tensor([5000]), torch.tensor([0]), torch.tensor([0]))


def test_wan22_5b_on_the_meta_device():
    with torch.device("meta"):
        model = WorldActionModel.from_wan_config(WAN22_TI2V_5B_TRANSFORMER)
        stock = WanTransformer3DModel(**WAN22_TI2V_5B_TRANSFORMER)
    assert sum(p.numel() for p in model.backbone.parameters()) == 4_999_787_712
    report = model.load_backbone_state_dict(stock.state_dict(), strict=False)
    assert report.missing == [] and report.unexpected == []
    report = model.load_backbone_state_dict({"not.a.wan.key": torch.zeros(1)}, strict=False)
    assert "not.a.wan.key" in report.unexpected and len(report.missing) > 0
    new = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("backbone."))
    assert 0 < new < 50_000_000  # state/action encoders and the action decoder
