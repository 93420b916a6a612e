"""Attention masks as data: ``mask[q, k] = True`` when token q may attend to token k.

Built from the layout's ``kind`` and ``block`` vectors alone ([WAM-AC] Figure 1, with the causal window
of its Section 3; ``W`` = ``window``, ``ctx(i)`` = the context frames CTX_j with
``i - W < j <= i``: the present of block i and the ``W - 1`` observations before it):

* CTX_j sees only itself (each context frame is encoded on its own, so its keys/values are the same
  whichever blocks read it and can be kept across control steps);
* every token of block i (HIST_i, STATE_i, VIDEO_i, ACTION_i) sees ``ctx(i)``: in every variant the
  action and the state read the present, at training time as at inference;
* STATE_i sees itself; ACTION_i sees STATE_i and itself (c_a = {c, l, s});
  VIDEO_i sees STATE_i and itself (c_v = {c, l, s});
* ``condition``: ACTION_i sees VIDEO_i and VIDEO_i sees ACTION_i (c_a adds v, c_v adds a);
* ``self_feedback``: HIST_i (the clean frames of time block i: the block generated at the previous
  control step, at inference) sees itself, and ACTION_i and VIDEO_i see HIST_i.

No clean token (CTX, HIST, STATE) sees a noisy one (VIDEO, ACTION), so the clean prefix's keys/values
do not depend on the noise and are cached across denoising steps (:func:`prefix_is_closed`).

Padding (a clip running past its episode's end, training only) is per sample: :func:`key_validity` marks
the padded CTX / HIST / VIDEO frames and ACTION steps, and :func:`mask_padded_keys` removes them as keys
from every query (each token keeps itself), so a real token's output never depends on padded values.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from wam.policies.world_action_model.config import WAMConfig
from wam.policies.world_action_model.token_layout import Kind, TokenLayout


@dataclass(frozen=True)
class MaskRules:
    condition: bool
    self_feedback: bool
    window: int

    @classmethod
    def from_config(cls, cfg: WAMConfig) -> MaskRules:
        return cls(condition=cfg.condition, self_feedback=cfg.self_feedback, window=cfg.window)


def attention_mask(layout: TokenLayout, rules: MaskRules) -> torch.Tensor:
    """``(S, S) bool`` mask for ``layout`` under ``rules`` (rows: queries, columns: keys)."""
    k, b = layout.kind, layout.block
    rk, ck = k[:, None], k[None, :]
    rb, cb = b[:, None], b[None, :]
    same = rb == cb

    def rows(kind: Kind) -> torch.Tensor:
        return rk == kind

    def cols(kind: Kind) -> torch.Tensor:
        return ck == kind

    m = rows(Kind.CTX) & cols(Kind.CTX) & same
    m = m | (~rows(Kind.CTX) & cols(Kind.CTX) & (cb <= rb) & (cb > rb - rules.window))
    m |= rows(Kind.STATE) & cols(Kind.STATE) & same
    m |= rows(Kind.ACTION) & (cols(Kind.ACTION) | cols(Kind.STATE)) & same
    m |= rows(Kind.VIDEO) & (cols(Kind.VIDEO) | cols(Kind.STATE)) & same
    if rules.condition:
        m |= rows(Kind.ACTION) & cols(Kind.VIDEO) & same
        m |= rows(Kind.VIDEO) & cols(Kind.ACTION) & same
    if rules.self_feedback:
        m |= (rows(Kind.HIST) | rows(Kind.ACTION) | rows(Kind.VIDEO)) & cols(Kind.HIST) & same
    return m


def prefix_is_closed(mask: torch.Tensor, n_clean: int) -> bool:
    """True when the first ``n_clean`` tokens attend only among themselves (their KV is cacheable)."""
    return not bool(mask[:n_clean, n_clean:].any())


def key_validity(
    layout: TokenLayout,
    context_mask: torch.Tensor,
    latent_mask: torch.Tensor | None,
    target_mask: torch.Tensor | None,
    action_mask: torch.Tensor,
) -> torch.Tensor:
    """``(B, S) bool``: which tokens of ``layout`` (training order) hold real data, per sample.

    context_mask: ``(B, n)`` real context frames; latent_mask: ``(B, F)`` real latent frames of the clip
    (HIST frames are ``1 .. n L``), or None without HIST; target_mask: ``(B, n L)`` real VIDEO target
    frames or None; action_mask: ``(B, n, H)`` real steps. STATE tokens are always real.
    """
    b, p = action_mask.shape[0], layout.tokens_per_frame
    sl = layout.slices()
    valid = torch.ones(b, layout.size, dtype=torch.bool, device=action_mask.device)
    valid[:, sl["ctx"]] = context_mask.to(valid.device).repeat_interleave(p, dim=1)
    if layout.n_hist:
        n_frames = layout.n_hist * layout.frames_per_block
        valid[:, sl["hist"]] = latent_mask[:, 1 : 1 + n_frames].to(valid.device).repeat_interleave(p, dim=1)
    if layout.has_video and target_mask is not None:
        valid[:, sl["video"]] = target_mask.to(valid.device).repeat_interleave(p, dim=1)
    valid[:, sl["action"]] = action_mask.reshape(b, -1).to(valid.device)
    return valid


def mask_padded_keys(mask: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Shared ``(S, S)`` mask and ``(B, S)`` validity -> ``(B, S, S)``: no query attends a padded key.

    Each token keeps attending to itself, so a padded query's row is never empty (SDPA would return
    NaN there, and NaN times a zero loss weight is still NaN).
    """
    eye = torch.eye(mask.shape[-1], dtype=torch.bool, device=mask.device)
    return mask[None] & (valid[:, None, :].to(mask.device) | eye[None])


def flex_block_mask(mask: torch.Tensor, heads: int | None = None, block_size: int = 128):
    """A ``torch.nn.attention.flex_attention`` ``BlockMask`` equal to a dense ``(S, S)`` bool mask.

    Fully masked ``block_size`` tiles are skipped by flex attention (the block sparsity a dense SDPA
    mask cannot exploit). ``heads=None`` broadcasts over heads.
    """
    from torch.nn.attention.flex_attention import create_block_mask

    dense = mask.to(torch.bool)
    s_q, s_k = dense.shape

    def mask_mod(b, h, q_idx, kv_idx):
        return dense[q_idx, kv_idx]

    return create_block_mask(
        mask_mod, B=None, H=heads, Q_LEN=s_q, KV_LEN=s_k, device=dense.device, BLOCK_SIZE=block_size
    )
