"""Attention masks as data: ``mask[q, k] = True`` when token q may attend to token k.

Built from the layout's ``kind`` and ``block`` vectors alone (Figure 1 of the world-action-model paper;
``s = 1`` under self-feedback, else 0; ``W`` = ``window``, unbounded when None):

* every token sees CTX (the context is visible to all); CTX sees only CTX;
* HIST_j (clean time block j) sees HIST_j' for ``j - W <= j' <= j`` (causal teacher forcing);
* VIDEO_i (time block i + s) sees the clean earlier blocks HIST_j, ``i + s - W <= j < i + s``, itself,
  and STATE_i (the paper's c_v = {c, l, s});
* STATE_i sees itself; ACTION_i sees STATE_i and itself (c_a = {c, l, s});
* ``condition``: ACTION_i sees VIDEO_i and VIDEO_i sees ACTION_i (c_a adds v, c_v adds a);
* ``self_feedback``: ACTION_i also sees HIST_i, the clean frames of its own time block (at inference, the
  block generated at the previous control step, carried as one extra clean context block).

No clean token (CTX, HIST, STATE) sees a noisy one (VIDEO, ACTION), so the clean prefix's keys/values
do not depend on the noise and are cached across denoising steps (:func:`prefix_is_closed`).

Padding (a clip running past its episode's end, training only) is per sample: :func:`key_validity` marks
the padded HIST / VIDEO frames and ACTION steps, and :func:`mask_padded_keys` removes them as keys from
every query (each token keeps itself), so a real token's output never depends on padded values.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from wam.models.config import WAMConfig
from wam.models.layout import Kind, TokenLayout


@dataclass(frozen=True)
class MaskRules:
    condition: bool
    self_feedback: bool
    window: int | None = None

    @classmethod
    def from_config(cls, cfg: WAMConfig) -> MaskRules:
        return cls(condition=cfg.condition, self_feedback=cfg.self_feedback, window=cfg.window)


def attention_mask(layout: TokenLayout, rules: MaskRules) -> torch.Tensor:
    """``(S, S) bool`` mask for ``layout`` under ``rules`` (rows: queries, columns: keys)."""
    k, b = layout.kind, layout.block
    rk, ck = k[:, None], k[None, :]
    rb, cb = b[:, None], b[None, :]
    s = 1 if rules.self_feedback else 0
    w = rules.window if rules.window is not None else layout.size + 1
    same = rb == cb

    def rows(kind: Kind) -> torch.Tensor:
        return rk == kind

    def cols(kind: Kind) -> torch.Tensor:
        return ck == kind

    m = cols(Kind.CTX).expand(layout.size, layout.size).clone()
    m |= rows(Kind.HIST) & cols(Kind.HIST) & (cb <= rb) & (cb >= rb - w)
    m |= rows(Kind.VIDEO) & cols(Kind.HIST) & (cb < rb + s) & (cb >= rb + s - w)
    m |= rows(Kind.VIDEO) & (cols(Kind.VIDEO) | cols(Kind.STATE)) & same
    m |= rows(Kind.STATE) & cols(Kind.STATE) & same
    m |= rows(Kind.ACTION) & (cols(Kind.ACTION) | cols(Kind.STATE)) & same
    if rules.condition:
        m |= rows(Kind.ACTION) & cols(Kind.VIDEO) & same
        m |= rows(Kind.VIDEO) & cols(Kind.ACTION) & same
    if rules.self_feedback:
        m |= rows(Kind.ACTION) & cols(Kind.HIST) & same
    return m


def prefix_is_closed(mask: torch.Tensor, n_clean: int) -> bool:
    """True when the first ``n_clean`` tokens attend only among themselves (their KV is cacheable)."""
    return not bool(mask[:n_clean, n_clean:].any())


def key_validity(
    layout: TokenLayout,
    latent_mask: torch.Tensor,
    target_mask: torch.Tensor | None,
    action_mask: torch.Tensor,
) -> torch.Tensor:
    """``(B, S) bool``: which tokens of ``layout`` (training order) hold real data, per sample.

    latent_mask: ``(B, F)`` real latent frames of the clip (HIST frames are ``1 .. n_hist L``);
    target_mask: ``(B, n L)`` real VIDEO target frames or None; action_mask: ``(B, n, H)`` real steps.
    CTX and STATE tokens are always real.
    """
    b, p = action_mask.shape[0], layout.tokens_per_frame
    sl = layout.slices()
    valid = torch.ones(b, layout.size, dtype=torch.bool, device=action_mask.device)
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
