"""wam.policies.world_action_model.token_layout / masks / mask_image: each variant's mask against a dense
reference ([WAM-AC] Figure 1)."""

import numpy as np
import pytest
import torch
from _plot_helpers import assert_plot, read_png
from _wam_helpers import tiny_config

from wam.policies.world_action_model.mask_image import display_order, group_labels, save_mask_png
from wam.policies.world_action_model.masks import MaskRules, attention_mask, prefix_is_closed
from wam.policies.world_action_model.token_layout import Kind, inference_layout, training_layout

NAMES = {Kind.CTX: "ctx", Kind.HIST: "hist", Kind.STATE: "state", Kind.VIDEO: "video", Kind.ACTION: "action"}

pytestmark = pytest.mark.usefixtures("one_thread")


def reference_allowed(q, k, variant, window):
    """[WAM-AC] Section 3 and Figure 1 with the causal window, written out pair by pair: may token q see
    token k?"""
    (qk, qb), (kk, kb) = q, k
    cond = variant in ("joint", "self_feedback")
    feedback = variant == "self_feedback"
    if qk == "ctx":
        return kk == "ctx" and kb == qb  # a context frame is encoded on its own
    if kk == "ctx":
        return qb - window < kb <= qb  # every token of block qb reads the present and W - 1 frames before
    if kb != qb:
        return False  # nothing else crosses blocks
    if qk in ("hist", "state"):
        return kk == qk
    if qk == "action":  # c_a = {c, l, s} (+ v under conditioning, + the fed-back block)
        return kk in ("action", "state") or (kk == "video" and cond) or (kk == "hist" and feedback)
    if qk == "video":  # c_v = {c, l, s} (+ a under conditioning, + the fed-back block)
        return kk in ("video", "state") or (kk == "action" and cond) or (kk == "hist" and feedback)
    raise AssertionError(qk)


def dense_reference(layout, variant, window):
    labels = [(NAMES[Kind(k)], b) for k, b in zip(layout.kind.tolist(), layout.block.tolist(), strict=True)]
    return torch.tensor([[reference_allowed(q, k, variant, window) for k in labels] for q in labels])


VARIANTS = ["action_only", "alignment", "joint", "self_feedback"]


def small(variant, **kw):
    kw.setdefault("window", 2)
    return tiny_config(variant, image_size=(32, 64), action_horizon=3, **kw)  # 2 tokens per latent frame


@pytest.mark.parametrize("window", [1, 2, 4])
@pytest.mark.parametrize("variant", VARIANTS)
def test_training_mask_matches_the_dense_reference(variant, window):
    cfg = small(variant, n_blocks=4, window=window)
    layout = training_layout(cfg)
    mask = attention_mask(layout, MaskRules.from_config(cfg))
    assert torch.equal(mask, dense_reference(layout, variant, window))
    assert prefix_is_closed(mask, layout.n_clean)


@pytest.mark.parametrize("window", [1, 3])
@pytest.mark.parametrize("variant", VARIANTS)
def test_inference_mask_matches_the_dense_reference(variant, window):
    cfg = small(variant, window=window)
    for n_ctx in range(1, window + 1):
        layout = inference_layout(cfg, n_ctx)
        assert layout.n_ctx == n_ctx and layout.n_blocks == 1 and int(layout.block[-1]) == n_ctx - 1
        mask = attention_mask(layout, MaskRules.from_config(cfg))
        assert torch.equal(mask, dense_reference(layout, variant, window))
        assert prefix_is_closed(mask, layout.n_clean)
        assert mask[layout.kind == Kind.ACTION][:, layout.kind == Kind.CTX].all()  # the whole window
    with pytest.raises(ValueError, match=f"n_ctx={window + 1}: a block reads 1 .. window={window}"):
        inference_layout(cfg, window + 1)


@pytest.mark.parametrize("window", [1, 2, 3])
@pytest.mark.parametrize("variant", VARIANTS)
def test_every_block_reads_the_present_within_its_window(variant, window):
    """The action and state tokens of block i see CTX_i (the observation at block i's start) and the
    W - 1 context frames before it, nothing older, in every variant: the question inference asks."""
    cfg = small(variant, n_blocks=3, window=window)
    lay = training_layout(cfg)
    m = attention_mask(lay, MaskRules.from_config(cfg))
    for i in range(3):
        for kind in (Kind.ACTION, Kind.STATE):
            rows = m[(lay.kind == kind) & (lay.block == i)]
            for j in range(3):
                seen = rows[:, (lay.kind == Kind.CTX) & (lay.block == j)]
                assert bool(seen.all()) == (i - window < j <= i) and bool(seen.any()) == bool(seen.all())


def test_context_frames_sit_at_their_blocks_start():
    cfg = small("joint", n_blocks=3)
    lay = training_layout(cfg)
    for i in range(3):
        ctx = lay.frame[(lay.kind == Kind.CTX) & (lay.block == i)].unique().tolist()
        action = lay.frame[(lay.kind == Kind.ACTION) & (lay.block == i)].unique().tolist()
        assert ctx == action == [2 * i]  # L = 2 latent frames per block
    shifted = lay.shifted(7)
    assert torch.equal(shifted.frame, lay.frame + 7) and torch.equal(shifted.kind, lay.kind)


def groups(layout):
    out = {}
    for k, b in zip(layout.kind.tolist(), layout.block.tolist(), strict=True):
        out[(NAMES[Kind(k)], b)] = out.get((NAMES[Kind(k)], b), 0) + 1
    return out


def test_layout_groups_per_variant():
    p, L, H, n = 2, 2, 3, 4  # tokens per latent frame, latent frames per block, horizon, blocks
    ctx = {("ctx", j): p for j in range(n)}
    action_only = groups(training_layout(small("action_only", n_blocks=n)))
    assert action_only == {
        **ctx,
        **{("state", i): 1 for i in range(n)},
        **{("action", i): H for i in range(n)},
    }  # no video tokens at all
    joint = groups(training_layout(small("joint", n_blocks=n)))
    assert not any(k[0] == "hist" for k in joint)
    assert {k: v for k, v in joint.items() if k[0] == "video"} == {("video", i): L * p for i in range(n)}
    assert {k: v for k, v in joint.items() if k[0] == "ctx"} == ctx
    feedback = groups(training_layout(small("self_feedback", n_blocks=n)))
    assert {k: v for k, v in feedback.items() if k[0] == "hist"} == {("hist", j): L * p for j in range(n)}
    assert groups(inference_layout(small("self_feedback"), 2)) == {
        ("ctx", 0): p,
        ("ctx", 1): p,
        ("hist", 1): L * p,
        ("state", 1): 1,
        ("video", 1): L * p,
        ("action", 1): H,
    }
    assert ("video", 0) not in groups(inference_layout(small("alignment")))  # the action cannot read it


def test_video_targets_sit_at_their_time_blocks_frames():
    for variant, shift in (("joint", 0), ("self_feedback", 1)):
        lay = training_layout(small(variant, n_blocks=3))
        for i in range(3):
            video = lay.frame[(lay.kind == Kind.VIDEO) & (lay.block == i)].unique().tolist()
            assert video == [1 + 2 * (i + shift), 2 + 2 * (i + shift)]
            if shift:  # the clean fed-back block of block i is time block i, just before its target
                hist = lay.frame[(lay.kind == Kind.HIST) & (lay.block == i)].unique().tolist()
                assert hist == [1 + 2 * i, 2 + 2 * i]


def test_figure1_statements():
    """A few cells read straight off [WAM-AC] Figure 1, independent of both implementations above."""
    cfg = small("joint", n_blocks=3, window=2)
    lay = training_layout(cfg)
    m = attention_mask(lay, MaskRules.from_config(cfg))

    def idx(kind, block):
        return int(((lay.kind == kind) & (lay.block == block)).nonzero()[0])

    a1, v1, v0, c0, c1, c2 = (
        idx(Kind.ACTION, 1),
        idx(Kind.VIDEO, 1),
        idx(Kind.VIDEO, 0),
        idx(Kind.CTX, 0),
        idx(Kind.CTX, 1),
        idx(Kind.CTX, 2),
    )
    assert m[a1, v1] and m[v1, a1] and not m[a1, v0] and not m[v1, v0]
    assert m[a1, c1] and m[a1, c0] and not m[a1, c2] and m[v1, c1]  # the present and one before it
    a2 = idx(Kind.ACTION, 2)
    assert m[a2, c2] and m[a2, c1] and not m[a2, c0]  # window 2: block 2 no longer reads frame 0
    assert not m[c1, c0] and m[c1, c1]
    off = small("alignment", n_blocks=3)
    m_off = attention_mask(training_layout(off), MaskRules.from_config(off))
    assert not m_off[a1, v1] and not m_off[v1, a1] and m_off[a1, c1] and m_off[v1, c1]


def test_mask_png(tmp_path):
    cfg = small("self_feedback", n_blocks=2)
    lay = training_layout(cfg)
    order = display_order(lay)
    assert sorted(order.tolist()) == list(range(lay.size))
    labels = [label for *_, label in group_labels(lay, order)]
    assert labels == ["c0", "h0", "v0", "s0", "a0", "c1", "h1", "v1", "s1", "a1"]
    mask = attention_mask(lay, MaskRules.from_config(cfg))
    path = save_mask_png(mask, lay, tmp_path / "m.png", "sf")
    img = assert_plot(path, (840, 840))  # 7 x 7 inches at 120 dpi
    # the picture shows the mask: another mask gives another picture, the same mask the same one
    other = save_mask_png(mask & ~torch.eye(lay.size, dtype=torch.bool), lay, tmp_path / "other.png", "sf")
    again = save_mask_png(mask, lay, tmp_path / "again.png", "sf")
    assert not np.array_equal(read_png(other), img) and np.array_equal(read_png(again), img)
    with pytest.raises(ValueError, match="expected"):
        save_mask_png(torch.ones(3, 3, dtype=torch.bool), lay, tmp_path / "bad.png")


def test_key_validity_marks_exactly_the_padded_tokens():
    from wam.policies.world_action_model import make_example_batch
    from wam.policies.world_action_model.batch import split_clip
    from wam.policies.world_action_model.masks import key_validity, mask_padded_keys

    cfg = tiny_config("self_feedback")
    lay = training_layout(cfg)
    batch = make_example_batch(cfg, 2, with_latents=True)
    batch["latent_mask"][0, 1] = False  # a padded HIST frame in sample 0
    batch["context_mask"][0, 2] = False  # and its last context frame
    _, _, target_mask = split_clip(batch["latents"], batch["latent_mask"], cfg)
    valid = key_validity(lay, batch["context_mask"], batch["latent_mask"], target_mask, batch["action_mask"])
    p = lay.tokens_per_frame
    sl = lay.slices()
    assert valid.shape == (2, lay.size)
    assert int((~valid[0]).sum()) == 2 * p and not valid[0, sl["hist"]][:p].any()
    assert not valid[0, sl["ctx"]][2 * p :].any() and valid[0, sl["ctx"]][: 2 * p].all()
    n_pad_actions = int((~batch["action_mask"][1]).sum())
    assert int((~valid[1]).sum()) == p + n_pad_actions  # the last latent frame and half a chunk
    assert not valid[1, sl["video"]][-p:].any() and valid[1, sl["ctx"]].all() and valid[:, sl["state"]].all()
    mask = attention_mask(lay, MaskRules.from_config(cfg))
    per_sample = mask_padded_keys(mask, valid)
    assert per_sample.shape == (2, lay.size, lay.size)
    assert not (per_sample & ~valid[:, None, :] & ~torch.eye(lay.size, dtype=torch.bool)).any()
    assert torch.equal(per_sample[:, :, valid.all(0)], mask[None, :, valid.all(0)].expand(2, -1, -1))
    assert per_sample.any(-1).all()  # no empty row


@pytest.mark.filterwarnings("ignore:flex_attention called without torch.compile")
def test_flex_block_mask_equals_the_dense_mask():
    """flex_attention with the BlockMask gives SDPA's masked output (CPU: forward only)."""
    import torch.nn.functional as F
    from torch.nn.attention.flex_attention import flex_attention

    from wam.policies.world_action_model.masks import flex_block_mask

    cfg = small("self_feedback", n_blocks=4, window=2)
    lay = training_layout(cfg)
    mask = attention_mask(lay, MaskRules.from_config(cfg))
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(1, 2, lay.size, 16, generator=g) for _ in range(3))
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[None, None])
    out = flex_attention(q, k, v, block_mask=flex_block_mask(mask, block_size=16))
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
