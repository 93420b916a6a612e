"""WorldActionModel.compute_loss: the switches act through the mask and the loss, as [WAM-AC] says."""

import pytest
import torch
from _wam_helpers import gen, tiny_config, tiny_model

from wam.policies.world_action_model import WorldActionModel, make_example_batch
from wam.policies.world_action_model.batch import split_clip

pytestmark = pytest.mark.usefixtures("one_thread")


def perturb_future(batch):
    out = dict(batch)
    lat = batch["latents"].clone()
    lat[:, :, 1:] += torch.randn(lat[:, :, 1:].shape, generator=gen(9))
    out["latents"] = lat
    return out


@pytest.mark.parametrize(
    ("variant", "reads_video"), [("alignment", False), ("joint", True), ("self_feedback", True)]
)
def test_action_loss_reads_the_future_video_only_under_condition(variant, reads_video):
    model = tiny_model(variant)
    batch = make_example_batch(model.config, 2, with_latents=True)
    with torch.no_grad():
        a = model.compute_loss(batch, generator=gen(1))
        b = model.compute_loss(perturb_future(batch), generator=gen(1))
    assert not torch.equal(a["loss_video"], b["loss_video"])
    assert torch.equal(a["loss_action"], b["loss_action"]) != reads_video


@pytest.mark.parametrize("variant", ["action_only", "alignment", "joint", "self_feedback"])
def test_the_action_reads_the_present_in_every_variant(variant):
    """Block n - 1's context frame (the observation at its start) reaches the action loss: only the last
    block reads it, so the early blocks' image of the clip start is not what the action is trained on."""
    model = tiny_model(variant)
    batch = make_example_batch(model.config, 2, with_latents=True)
    later = dict(batch, context_latents=batch["context_latents"].clone())
    later["context_latents"][:, :, -1] += torch.randn(
        later["context_latents"][:, :, -1].shape, generator=gen(3)
    )
    with torch.no_grad():
        a, b = model.compute_loss(batch, generator=gen(1)), model.compute_loss(later, generator=gen(1))
    assert not torch.equal(a["loss_action"], b["loss_action"])


def test_action_only_has_no_video_path():
    model = tiny_model("action_only")
    batch = make_example_batch(model.config, 2)  # a video clip
    cfg = model.config
    others = [t for t in range(cfg.video_frames) if t % cfg.frames_per_block]  # not a context frame
    changed = dict(batch, video=batch["video"].clone())
    changed["video"][:, :, others] = -changed["video"][:, :, others]
    with torch.no_grad():
        a = model.compute_loss(batch, generator=gen(1))
        b = model.compute_loss(changed, generator=gen(1))
    assert float(a["loss_video"]) == 0.0
    assert torch.equal(a["loss"], a["loss_action"]) and torch.equal(a["loss"], b["loss"])
    assert not model.backbone.proj_out.weight.requires_grad
    pre = make_example_batch(model.config, 2, with_latents=True)
    assert "latents" not in pre  # pre-encoded: the context frames alone
    assert torch.isfinite(model.compute_loss(pre)["loss"])


def grads(model, loss):
    model.zero_grad(set_to_none=True)
    loss.backward()
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("align", [0.0, 0.5])
def test_with_lambda_zero_the_video_loss_never_reaches_the_backbone(align):
    model = tiny_model("joint", align=align)  # video tokens exist and the action reads them
    batch = make_example_batch(model.config, 2, with_latents=True)
    g_loss = grads(model, model.compute_loss(batch, generator=gen(2))["loss"])
    out = model.compute_loss(batch, generator=gen(2))
    g_act = grads(model, out["loss_action"])
    same = g_loss.keys() == g_act.keys() and all(torch.equal(g_loss[n], g_act[n]) for n in g_loss)
    assert same == (align == 0.0)
    assert out["loss_video"].requires_grad == (align > 0) and float(out["loss_video"]) > 0


def test_self_feedback_video_target_runs_one_block_ahead():
    cfg = tiny_config("self_feedback")  # 3 blocks, 2 latent frames per block
    lat = torch.arange(1 + 2 * 4, dtype=torch.float32).view(1, 1, -1, 1, 1).expand(1, 768, -1, 4, 8)
    mask = torch.ones(1, 9, dtype=torch.bool)
    hist, target, tmask = split_clip(lat, mask, cfg)
    assert hist[0, 0, :, 0, 0].tolist() == [1, 2, 3, 4, 5, 6]  # time blocks 0, 1, 2 (clean)
    assert target[0, 0, :, 0, 0].tolist() == [3, 4, 5, 6, 7, 8]  # time blocks 1, 2, 3: one ahead
    hist_j, target_j, _ = split_clip(lat[:, :, :7], mask[:, :7], tiny_config("joint"))
    assert hist_j is None and target_j[0, 0, :, 0, 0].tolist() == [1, 2, 3, 4, 5, 6]
    model = tiny_model("self_feedback")
    batch = make_example_batch(model.config, 2, with_latents=True)
    last = dict(batch, latents=batch["latents"].clone())
    last["latents"][:, :, -2:] += 1.0  # only the last time block (the target of action block n - 1)
    with torch.no_grad():
        a, b = model.compute_loss(batch, generator=gen(1)), model.compute_loss(last, generator=gen(1))
    assert not torch.equal(a["loss_video"], b["loss_video"])


def test_every_trainable_parameter_gets_a_gradient_in_every_variant():
    """So DDP runs without find_unused_parameters."""
    for variant in ("action_only", "alignment", "joint", "self_feedback"):
        model = tiny_model(variant)
        model.compute_loss(make_example_batch(model.config, 2), generator=gen(0))["loss"].backward()
        missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
        assert missing == [], (variant, missing)


def test_gradient_checkpointing_changes_nothing_but_memory():
    model = tiny_model("joint").train()
    batch = make_example_batch(model.config, 2, with_latents=True)
    ref = grads(model, model.compute_loss(batch, generator=gen(3))["loss"])
    model.gradient_checkpointing_enable()
    ckpt = grads(model, model.compute_loss(batch, generator=gen(3))["loss"])
    for n in ref:
        torch.testing.assert_close(ckpt[n], ref[n], atol=1e-6, rtol=1e-5)


def test_bf16_autocast_and_bf16_weights():
    model = tiny_model("self_feedback")
    batch = make_example_batch(model.config, 2)
    with torch.no_grad():
        ref = model.compute_loss(batch, generator=gen(4))["loss"]
        with torch.autocast("cpu", dtype=torch.bfloat16):
            amp = model.compute_loss(batch, generator=gen(4))["loss"]
        bf16 = model.to(torch.bfloat16).compute_loss(batch, generator=gen(4))["loss"]
    assert amp.dtype == bf16.dtype == torch.float32
    assert abs(float(amp) - float(ref)) < 0.05 * float(ref) and abs(float(bf16) - float(ref)) < 0.05 * float(
        ref
    )


def test_extra_conditioning_hook():
    model = tiny_model("joint")
    batch = make_example_batch(model.config, 2, with_latents=True)
    batch["advantage"] = torch.tensor([1.0, 0.0])
    dim = model.config.backbone.inner_dim

    class Indicator(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.table = torch.nn.Embedding(2, dim)

        def forward(self, b):
            return self.table(b["advantage"].long())

    with torch.no_grad():
        before = model.compute_loss(batch, generator=gen(5))["loss"]
    model.extra_conditioner = Indicator()
    out = model.compute_loss(batch, generator=gen(5))
    assert not torch.equal(out["loss"], before)
    out["loss"].backward()
    assert model.extra_conditioner.table.weight.grad is not None


def test_trains_through_accelerate():
    from accelerate import Accelerator

    model = tiny_model("joint")
    acc = Accelerator(cpu=True)
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-3)
    wrapped, opt = acc.prepare(model, opt)
    batch = make_example_batch(model.config, 4, with_latents=True)
    losses = []
    for _ in range(8):
        out = wrapped(batch, generator=gen(0))
        acc.backward(out["loss"])
        opt.step()
        opt.zero_grad()
        losses.append(float(out["loss"]))
    assert losses[-1] < losses[0]


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        (
            "actions",
            torch.zeros(2, 3, 5, 7),
            r"batch\['actions'\] has shape \(2, 3, 5, 7\); expected \(B=2, n_blocks=3, "
            r"action_horizon=6, action_dim=7\)",
        ),
        (
            "action_mask",
            torch.ones(2, 3, 6),
            r"batch\['action_mask'\] has dtype torch.float32; expected torch.bool",
        ),
        (
            "state",
            torch.zeros(2, 3, 7),
            r"batch\['state'\] has shape \(2, 3, 7\); expected \(B=2, n_blocks=3, state_dim=8\)",
        ),
        (
            "video",
            torch.zeros(2, 3, 25, 64, 128),
            r"batch\['video'\] has 25 frames on axis 2; expected video_frames=33 "
            r"for n_blocks=3, self_feedback=True",
        ),
        (
            "video",
            torch.zeros(2, 3, 33, 64, 64),
            r"batch\['video'\] has shape \(2, 3, 33, 64, 64\); expected \(B=2, 3=3, "
            r"T, H=64, W=128\)",
        ),
        ("task", ["only one"], r"batch\['task'\] must be a list of 2"),
        (
            "state",
            torch.zeros(2, 3, 8, device="meta"),
            r"batch\['state'\] is on meta but the model is on cpu",
        ),
    ],
)
def test_bad_batches_name_the_tensor_and_the_expected_shape(key, value, message):
    model = tiny_model("self_feedback")
    batch = make_example_batch(model.config, 2)
    batch[key] = value
    with pytest.raises(ValueError, match=message):
        model.compute_loss(batch)


def test_bad_latents_and_missing_video():
    model = tiny_model("joint")
    batch = make_example_batch(model.config, 2, with_latents=True)
    with pytest.raises(
        ValueError, match=r"batch\['latents'\] has shape \(2, 16, 7, 4, 8\); expected \(B=2, C=768"
    ):
        model.compute_loss({**batch, "latents": torch.zeros(2, 16, 7, 4, 8)})
    with pytest.raises(
        ValueError,
        match=r"batch\['context_latents'\] has shape \(2, 768, 1, 4, 8\); expected \(B=2, C=768, "
        r"n_blocks=3",
    ):
        model.compute_loss({**batch, "context_latents": batch["context_latents"][:, :, :1]})
    with pytest.raises(KeyError, match="no 'context_latents'"):
        model.compute_loss({k: v for k, v in batch.items() if k != "context_latents"})
    with pytest.raises(KeyError, match="no 'latents'"):
        model.compute_loss({k: v for k, v in batch.items() if k != "latents"})
    with pytest.raises(KeyError, match="needs 'video'"):
        encoded = ("latents", "latent_mask", "context_latents", "context_mask")
        model.compute_loss({k: v for k, v in batch.items() if k not in encoded})
    with pytest.raises(
        ValueError, match=r"batch\['text'\] has shape \(2, 5, 32\); expected \(B=2, text_len=32"
    ):
        model.compute_loss({**batch, "text": torch.zeros(2, 5, 32)})


def test_video_batch_equals_its_pre_encoded_latents():
    from wam.policies.world_action_model.batch import context_frame_index, latent_mask_from_video_mask

    model = tiny_model("joint")
    batch = make_example_batch(model.config, 2)
    pre = {k: v for k, v in batch.items() if k not in ("video", "video_mask")}
    pre["latents"] = model.encode_video(batch["video"])
    pre["latent_mask"] = latent_mask_from_video_mask(batch["video_mask"])
    pre["context_latents"] = model.encode_context(batch["video"])
    pre["context_mask"] = batch["video_mask"][:, context_frame_index(model.config)]
    pre["text"] = model.text_states(batch["task"])
    assert pre["latent_mask"][-1].tolist() == [True] * 6 + [False]
    assert pre["context_latents"].shape == (2, 768, 3, 4, 8)
    with torch.no_grad():
        a, b = model.compute_loss(batch, generator=gen(6)), model.compute_loss(pre, generator=gen(6))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_context_frames_are_the_observations_at_the_blocks_start():
    """Block i's context frame is video frame frames_per_block * i, encoded on its own."""
    model = tiny_model("joint")
    cfg = model.config
    video = torch.linspace(-1, 1, cfg.video_frames).view(1, 1, -1, 1, 1).expand(2, 3, -1, *cfg.image_size)
    ctx = model.encode_context(video)
    for i in range(cfg.n_blocks):
        one = model.encode_video(video[:, :, cfg.frames_per_block * i][:, :, None])
        assert torch.equal(ctx[:, :, i : i + 1], one)
    torch.testing.assert_close(ctx[:, :, :1], model.encode_video(video)[:, :, :1])  # = the clip's first


def test_wam_is_built_from_diffusers_classes():
    from diffusers import WanTransformer3DModel

    model = WorldActionModel(tiny_config("joint"))
    assert isinstance(model.backbone, WanTransformer3DModel)
    assert set(model.frozen_modules()) == {"codec", "text_encoder"}
    assert not any(n.startswith(("frozen", "codec", "text")) for n in model.state_dict())


def _perturb_padding(batch):
    """The same batch with its padded action steps and padded latent frames replaced by other values."""
    out = dict(batch)
    acts, ctx = batch["actions"].clone(), batch["context_latents"].clone()
    acts[~batch["action_mask"]] += 5.0
    ctx.transpose(1, 2)[~batch["context_mask"]] += 5.0
    out["actions"], out["context_latents"] = acts, ctx
    if "latents" in batch:
        lat = batch["latents"].clone()
        lat.transpose(1, 2)[~batch["latent_mask"]] += 5.0
        out["latents"] = lat
    return out


@pytest.mark.parametrize("variant", ["action_only", "alignment", "joint", "self_feedback"])
def test_padded_steps_and_frames_reach_no_real_token(variant):
    model = tiny_model(variant)
    batch = make_example_batch(model.config, 2, with_latents=True)
    batch["action_mask"][-1, -1] = False  # the last block lies past the episode end: so does its start
    batch["context_mask"][-1, -1] = False
    assert not batch["action_mask"].all() and (variant == "action_only" or not batch["latent_mask"].all())
    with torch.no_grad():
        a = model.compute_loss(batch, generator=gen(1))
        b = model.compute_loss(_perturb_padding(batch), generator=gen(1))
    for key in ("loss_action", "loss_video"):
        assert torch.isfinite(a[key])
        torch.testing.assert_close(a[key], b[key], rtol=1e-6, atol=1e-7, msg=key)


class _EveryKeyValidYetPerSample:
    """A validity whose ``all()`` says False although every key is valid: forces the per-sample path."""

    def __init__(self, valid: torch.Tensor):
        self.valid = valid

    def all(self) -> torch.Tensor:
        return torch.tensor(False)

    def __getitem__(self, index):
        return self.valid[index]


def test_unpadded_batches_keep_the_shared_mask_and_the_same_losses(monkeypatch):
    """Without padding the shared ``(S, S)`` mask is used as is (no per-sample ``(B, S, S)`` mask is
    built), and that shortcut gives the losses the per-sample path gives when every key is valid."""
    import wam.policies.world_action_model.model as model_module

    model = tiny_model("joint")
    batch = make_example_batch(model.config, 2, with_latents=True)
    batch["action_mask"][:] = True
    batch["latent_mask"][:] = True
    batch["context_mask"][:] = True
    built = []
    real_mask, real_validity = model_module.mask_padded_keys, model_module.key_validity

    def spy(mask, valid):
        out = real_mask(mask, valid)
        built.append(tuple(out.shape))
        return out

    monkeypatch.setattr(model_module, "mask_padded_keys", spy)
    with torch.no_grad():
        shared = model.compute_loss(batch, generator=gen(1))
        assert built == []  # the shortcut: no per-sample mask for an unpadded batch
        forced = lambda *a: _EveryKeyValidYetPerSample(real_validity(*a))  # noqa: E731
        monkeypatch.setattr(model_module, "key_validity", forced)
        per_sample = model.compute_loss(batch, generator=gen(1))
    assert len(built) == 1 and built[0][0] == 2  # now a (B, S, S) mask was built and used
    for key in ("loss", "loss_action", "loss_video"):
        torch.testing.assert_close(per_sample[key], shared[key], rtol=1e-5, atol=1e-6, msg=key)
    padded = make_example_batch(model.config, 2, with_latents=True)  # and a padded batch builds one
    monkeypatch.setattr(model_module, "key_validity", real_validity)
    with torch.no_grad():
        model.compute_loss(padded, generator=gen(1))
    assert len(built) == 2


def feedback_model(**augment):
    model = tiny_model("self_feedback")
    return WorldActionModel(model.config.replace(**augment)) if augment else model


def test_feedback_dropout_feeds_the_first_querys_still_block():
    """With feedback_dropout = 1 every HIST block is its context frame repeated and encoded, exactly what
    the closed-loop session feeds on an episode's first query; for the pixel codec, a still block is the
    context latent repeated over the block's latent frames."""
    from wam.policies.world_action_model.sampling import ClosedLoopSession

    model = feedback_model(feedback_dropout=1.0)
    cfg, L = model.config, model.config.latent_frames_per_block
    batch = make_example_batch(cfg, 2)
    valid = torch.ones(2, cfg.latent_frames, dtype=torch.bool)
    hist, _, _ = split_clip(model.encode_video(batch["video"]), valid, cfg)
    out = model._augment_feedback(hist, batch, gen(1))
    ctx = model.encode_context(batch["video"])  # (B, C, n, h, w)
    torch.testing.assert_close(out, ctx.repeat_interleave(L, dim=2))
    session = ClosedLoopSession(model.eval(), seed=0)
    session.reset("put the bowl on the plate")
    first = batch["video"][:1, :, 0]  # the clip's first context frame as an observation
    session.sampler(first, torch.zeros(1, cfg.state_dim))
    torch.testing.assert_close(session.feedback, out[:1, :, :L])


def test_feedback_augmentation_acts_in_training_only():
    plain = tiny_model("self_feedback")
    batch = make_example_batch(plain.config, 2)
    for augment in ({"feedback_dropout": 0.5}, {"feedback_noise": 0.5}):
        model = feedback_model(**augment)
        model.load_state_dict(plain.state_dict())
        with torch.no_grad():
            reference = plain.compute_loss(batch, generator=gen(1))["loss_action"]
            trained = model.train().compute_loss(batch, generator=gen(1))["loss_action"]
            evaluated = model.eval().compute_loss(batch, generator=gen(1))["loss_action"]
        assert not torch.equal(trained, reference), augment
        assert torch.equal(evaluated, plain.eval().compute_loss(batch, generator=gen(1))["loss_action"])


def test_feedback_noise_keeps_the_block_between_truth_and_noise():
    """feedback_noise = 1: each HIST block is (1 - s) x + s eps with one s per block, so its correlation
    with the truth varies across blocks and none is exactly the truth."""
    model = feedback_model(feedback_noise=1.0)
    cfg, L = model.config, model.config.latent_frames_per_block
    batch = make_example_batch(cfg, 4)
    lat = model.encode_video(batch["video"])
    hist, _, _ = split_clip(lat, torch.ones(4, cfg.latent_frames, dtype=bool), cfg)
    out = model._augment_feedback(hist, batch, gen(2))
    assert out.shape == hist.shape
    blocks_in, blocks_out = hist.unflatten(2, (cfg.n_blocks, L)), out.unflatten(2, (cfg.n_blocks, L))
    corr = [
        torch.corrcoef(torch.stack([blocks_in[b, :, i].flatten(), blocks_out[b, :, i].flatten()]))[0, 1]
        for b in range(4)
        for i in range(cfg.n_blocks)
    ]
    assert all(c < 1 - 1e-4 for c in corr) and max(corr) - min(corr) > 0.1


@pytest.mark.parametrize("p", [1.0, 0.01])
def test_feedback_dropout_refuses_a_pre_encoded_batch(p):
    """Whether or not a block is drawn for dropout: the error does not depend on the draw."""
    model = feedback_model(feedback_dropout=p)
    batch = make_example_batch(model.config, 2, with_latents=True)
    with pytest.raises(ValueError, match=f"feedback_dropout={p} needs the batch's 'video'"):
        model.compute_loss(batch, generator=gen(1))
