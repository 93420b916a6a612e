"""wam.models.layout / masks / mask_image: each variant's mask against a dense reference (Figure 1)."""

import numpy as np
import pytest
import torch
from _model_helpers import tiny_config
from _plot_helpers import assert_plot, read_png

from wam.models.layout import Kind, inference_layout, training_layout
from wam.models.mask_image import display_order, group_labels, save_mask_png
from wam.models.masks import MaskRules, attention_mask, prefix_is_closed

NAMES = {Kind.CTX: "ctx", Kind.HIST: "hist", Kind.STATE: "state", Kind.VIDEO: "video", Kind.ACTION: "action"}
BIG = 10**9


def reference_allowed(q, k, variant, window):
    """Figure 1 / Section 3, written out pair by pair: may token q attend to token k?"""
    (qk, qb), (kk, kb) = q, k
    cond = variant in ("joint", "self_feedback")
    feedback = variant == "self_feedback"
    shift = 1 if feedback else 0
    w = BIG if window is None else window
    if kk == "ctx":
        return True  # the context is visible to every token
    if qk == "ctx":
        return False
    if qk == "hist":  # clean blocks: causal among themselves
        return kk == "hist" and qb - w <= kb <= qb
    if qk == "state":
        return kk == "state" and kb == qb
    if qk == "video":  # target = time block qb + shift; sees the clean blocks before it, itself, its state
        if kk == "hist":
            return max(0, qb + shift - w) <= kb < qb + shift
        if kk in ("video", "state"):
            return kb == qb
        return kk == "action" and cond and kb == qb
    if qk == "action":
        if kk in ("action", "state"):
            return kb == qb
        if kk == "video":
            return cond and kb == qb
        return kk == "hist" and feedback and kb == qb  # the fed-back block of its own time
    raise AssertionError(qk)


def dense_reference(layout, variant, window):
    labels = [(NAMES[Kind(k)], b) for k, b in zip(layout.kind.tolist(), layout.block.tolist(), strict=True)]
    return torch.tensor([[reference_allowed(q, k, variant, window) for k in labels] for q in labels])


VARIANTS = ["action_only", "alignment", "joint", "self_feedback"]


def small(variant, **kw):
    return tiny_config(variant, image_size=(32, 64), action_horizon=3, **kw)  # 2 tokens per latent frame


@pytest.mark.parametrize("window", [None, 1, 2])
@pytest.mark.parametrize("variant", VARIANTS)
def test_training_mask_matches_the_dense_reference(variant, window):
    cfg = small(variant, n_blocks=4, window=window)
    layout = training_layout(cfg)
    mask = attention_mask(layout, MaskRules.from_config(cfg))
    assert torch.equal(mask, dense_reference(layout, variant, window))
    assert prefix_is_closed(mask, layout.n_clean)


@pytest.mark.parametrize("variant", VARIANTS)
def test_inference_mask_matches_the_dense_reference(variant):
    cfg = small(variant)
    layout = inference_layout(cfg)
    mask = attention_mask(layout, MaskRules.from_config(cfg))
    assert torch.equal(mask, dense_reference(layout, variant, None))
    assert prefix_is_closed(mask, layout.n_clean)


def groups(layout):
    out = {}
    for k, b in zip(layout.kind.tolist(), layout.block.tolist(), strict=True):
        out[(NAMES[Kind(k)], b)] = out.get((NAMES[Kind(k)], b), 0) + 1
    return out


def test_layout_groups_per_variant():
    p, L, H, n = 2, 2, 3, 4  # tokens per latent frame, latent frames per block, horizon, blocks
    action_only = groups(training_layout(small("action_only", n_blocks=n)))
    assert action_only == {
        ("ctx", -1): p,
        **{("state", i): 1 for i in range(n)},
        **{("action", i): H for i in range(n)},
    }  # no video tokens at all
    joint = groups(training_layout(small("joint", n_blocks=n)))
    assert {k: v for k, v in joint.items() if k[0] == "hist"} == {("hist", j): L * p for j in range(n - 1)}
    assert {k: v for k, v in joint.items() if k[0] == "video"} == {("video", i): L * p for i in range(n)}
    feedback = groups(training_layout(small("self_feedback", n_blocks=n)))
    assert {k for k in feedback if k[0] == "hist"} == {("hist", j) for j in range(n)}
    assert groups(inference_layout(small("self_feedback"))) == {
        ("ctx", -1): p,
        ("hist", 0): L * p,
        ("state", 0): 1,
        ("video", 0): L * p,
        ("action", 0): H,
    }
    assert ("video", 0) not in groups(inference_layout(small("alignment")))  # the action cannot read it


def test_video_targets_sit_at_their_time_blocks_frames():
    for variant, shift in (("joint", 0), ("self_feedback", 1)):
        lay = training_layout(small(variant, n_blocks=3))
        for i in range(3):
            video = lay.frame[(lay.kind == Kind.VIDEO) & (lay.block == i)].unique().tolist()
            assert video == [1 + 2 * (i + shift), 2 + 2 * (i + shift)]
            if i + shift < lay.n_hist:  # the clean copy of the same time block shares the positions
                hist = lay.frame[(lay.kind == Kind.HIST) & (lay.block == i + shift)].unique().tolist()
                assert hist == video
            action = lay.frame[(lay.kind == Kind.ACTION) & (lay.block == i)].unique().tolist()
            assert action == [2 * i]


def test_figure1_statements():
    """A few cells read straight off Figure 1, independent of both implementations above."""
    cfg = small("joint", n_blocks=3)
    lay = training_layout(cfg)
    m = attention_mask(lay, MaskRules.from_config(cfg))

    def idx(kind, block):
        return int(((lay.kind == kind) & (lay.block == block)).nonzero()[0])

    a1, v1, v0, h0 = idx(Kind.ACTION, 1), idx(Kind.VIDEO, 1), idx(Kind.VIDEO, 0), idx(Kind.HIST, 0)
    assert m[a1, v1] and m[v1, a1] and not m[a1, v0] and not m[v1, v0] and m[v1, h0] and not m[a1, h0]
    off = small("alignment", n_blocks=3)
    m_off = attention_mask(training_layout(off), MaskRules.from_config(off))
    assert not m_off[a1, v1] and not m_off[v1, a1] and m_off[v1, h0]


def test_mask_png(tmp_path):
    cfg = small("self_feedback", n_blocks=2)
    lay = training_layout(cfg)
    order = display_order(lay)
    assert sorted(order.tolist()) == list(range(lay.size))
    labels = [label for *_, label in group_labels(lay, order)]
    assert labels == ["ctx", "h0", "v0", "s0", "a0", "h1", "v1", "s1", "a1"]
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
    from wam.models import make_example_batch
    from wam.models.batch import split_clip
    from wam.models.masks import key_validity, mask_padded_keys

    cfg = tiny_config("self_feedback")
    lay = training_layout(cfg)
    batch = make_example_batch(cfg, 2, with_latents=True)
    batch["latent_mask"][0, 1] = False  # a padded HIST frame in sample 0
    _, _, _, target_mask = split_clip(batch["latents"], batch["latent_mask"], cfg)
    valid = key_validity(lay, batch["latent_mask"], target_mask, batch["action_mask"])
    p = lay.tokens_per_frame
    sl = lay.slices()
    assert valid.shape == (2, lay.size)
    assert int((~valid[0]).sum()) == p and not valid[0, sl["hist"]][:p].any()
    n_pad_actions = int((~batch["action_mask"][1]).sum())
    assert int((~valid[1]).sum()) == p + n_pad_actions  # the last latent frame and half a chunk
    assert not valid[1, sl["video"]][-p:].any() and valid[:, sl["ctx"]].all() and valid[:, sl["state"]].all()
    mask = attention_mask(lay, MaskRules.from_config(cfg))
    per_sample = mask_padded_keys(mask, valid)
    assert per_sample.shape == (2, lay.size, lay.size)
    assert not (per_sample & ~valid[:, None, :] & ~torch.eye(lay.size, dtype=torch.bool)).any()
    assert torch.equal(per_sample[:, :, valid.all(0)], mask[None, :, valid.all(0)].expand(2, -1, -1))
    assert per_sample.any(-1).all()  # no empty row
