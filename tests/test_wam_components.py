"""Frozen components loaded through the real code: tiny random Wan / VAE / UMT5 / tokenizer folders on disk,
the pixel codec for tiny configs, the byte text stand-in, the per-instruction cache."""

import json

import pytest
import torch
from _wam_helpers import gen

from wam.policies.world_action_model import WorldActionModel, make_example_batch
from wam.policies.world_action_model.codecs import PixelPatchCodec, WanVAECodec
from wam.policies.world_action_model.sampling import ClosedLoopSession
from wam.policies.world_action_model.text import ByteTextEncoder, TextEmbeddingCache, UMT5TextEncoder
from wam.policies.world_action_model.tiny_components import save_tiny_wan_folder

SMALL = dict(image_size=(32, 64), text_len=16, n_blocks=2, action_horizon=4, window=2)


@pytest.fixture(scope="module")
def wan_folder(tmp_path_factory):
    return save_tiny_wan_folder(tmp_path_factory.mktemp("wan"), latent_channels=16, text_dim=32)


def test_backbone_from_a_wan_folder_reports_keys_and_new_modules(wan_folder):
    model, report = WorldActionModel.from_wan_pretrained(wan_folder, **SMALL)
    assert report.missing == [] and report.unexpected == [] and report.mismatched == []
    assert report.initialised and all(
        n.split(".")[0] in ("state_encoder", "action_encoder", "action_decoder") for n in report.initialised
    )
    from diffusers import WanTransformer3DModel

    stock = WanTransformer3DModel.from_pretrained(wan_folder, subfolder="transformer")
    ours = model.backbone.state_dict()
    assert all(torch.equal(ours[k], v) for k, v in stock.state_dict().items())
    assert model.config.backbone.in_channels == 16 and model.config.components_path == str(wan_folder)


@pytest.mark.parametrize("variant", ["joint", "self_feedback"])
def test_trains_and_samples_with_the_wan_vae_and_umt5(wan_folder, variant):
    from wam.policies.world_action_model.config import VARIANTS

    model, _ = WorldActionModel.from_wan_pretrained(wan_folder, **SMALL, **VARIANTS[variant])
    assert isinstance(model.frozen_modules()["codec"], WanVAECodec)
    assert isinstance(model.frozen_modules()["text_encoder"], UMT5TextEncoder)
    batch = make_example_batch(model.config, 2)
    out = model.compute_loss(batch, generator=gen(0))
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and all(
        not p.requires_grad for p in model.frozen_modules()["codec"].parameters()
    )
    s = ClosedLoopSession(model.eval(), steps=2)
    s.reset(batch["task"][0])
    res = s.step(batch["video"][:1, :, 0], torch.zeros(1, 8))
    assert res.actions.shape == (1, 4, 7) and res.video.shape == (1, 16, 2, 2, 4)


def test_vae_context_latent_of_one_frame_equals_the_clips_first(wan_folder):
    codec = WanVAECodec.from_pretrained(wan_folder / "vae")
    video = torch.rand(1, 3, 9, 32, 64, generator=gen(1)) * 2 - 1
    clip, first = codec.encode(video), codec.encode(video[:, :, :1])
    assert clip.shape == (1, 16, 3, 2, 4)
    torch.testing.assert_close(first, clip[:, :, :1], atol=1e-5, rtol=1e-5)
    mean = torch.tensor(codec.vae.config.latents_mean).view(1, -1, 1, 1, 1)
    raw = codec.vae.encode(video).latent_dist.mode()
    std = torch.tensor(codec.vae.config.latents_std).view(1, -1, 1, 1, 1)
    torch.testing.assert_close(clip, (raw - mean) / std)  # the Wan pipelines' normalisation
    assert codec.decode(clip).shape == video.shape


def test_wrong_channel_count_is_a_clear_error(tmp_path):
    folder = save_tiny_wan_folder(tmp_path, latent_channels=16, vae_channels=8)
    with pytest.raises(
        ValueError,
        match=r"vae/config.json: z_dim=8 latent channels, but the backbone expects "
        r"in_channels=16",
    ):
        WorldActionModel.from_wan_pretrained(folder, **SMALL)
    cfg = json.loads((folder / "transformer" / "config.json").read_text())
    (folder / "transformer" / "config.json").write_text(json.dumps({**cfg, "image_dim": 1280}))
    with pytest.raises(ValueError, match="image_dim=1280"):
        WorldActionModel.from_wan_pretrained(folder, **SMALL)


def test_tokenizer_is_real_and_text_is_cached(wan_folder):
    enc = UMT5TextEncoder.from_pretrained(wan_folder, text_len=16)
    ids = enc.tokenizer(["pick up the black bowl", "open the middle drawer"]).input_ids
    assert enc.tokenizer.unk_token_id not in sum(ids, []) and ids[0] != ids[1]
    states = enc.encode(["put both moka pots on the stove"])
    n = len(enc.tokenizer("put both moka pots on the stove").input_ids)
    assert (
        states.shape == (1, 16, 32) and bool((states[0, n:] == 0).all()) and bool((states[0, :n] != 0).any())
    )
    calls = []
    cache = TextEmbeddingCache(enc)
    original = enc.encode
    enc.encode = lambda texts: calls.append(list(texts)) or original(texts)
    a = cache(["a", "b", "a"], "cpu", torch.float32)
    b = cache(["b", "a"], "cpu", torch.float32)
    assert calls == [["a", "b"]] and torch.equal(a[1], b[0]) and torch.equal(a[0], a[2])


def test_pixel_patch_codec_for_tiny_configs():
    codec = PixelPatchCodec(16)
    still = (torch.rand(2, 3, 1, 64, 128, generator=gen(2)) * 2 - 1).expand(-1, -1, 9, -1, -1)
    lat = codec.encode(still)
    assert lat.shape == (2, 768, 3, 4, 8)
    assert torch.equal(codec.decode(lat), still)  # exact for a still scene
    video = torch.rand(1, 3, 9, 64, 128, generator=gen(3)) * 2 - 1
    assert torch.equal(codec.encode(video[:, :, :1]), codec.encode(video)[:, :, :1])
    with pytest.raises(
        ValueError, match=r"video has shape \(1, 3, 8, 64, 128\); expected \(B, 3, 1 \+ 4k, H, W\)"
    ):
        codec.encode(video[:, :, :8])


def test_byte_text_encoder_is_deterministic_and_distinguishes_instructions():
    a, b = ByteTextEncoder(32, 24), ByteTextEncoder(32, 24)
    x = a.encode(["open the drawer", "close the drawer"])
    assert torch.equal(x, b.encode(["open the drawer", "close the drawer"])) and not torch.equal(x[0], x[1])
    assert bool((x[0, len("open the drawer") :] == 0).all())
