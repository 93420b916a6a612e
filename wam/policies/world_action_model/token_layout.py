"""Token layout of one sequence: what each token is (kind, block) and where it sits (RoPE position).

Order (clean tokens first, so the cacheable prefix is contiguous)::

    [ CTX_0 .. CTX_c-1 | HIST_b .. | STATE_b .. | VIDEO_b .. | ACTION_b .. ]
      ------------- clean (tau = 1) -----------   ---- noisy (denoised) ----

CTX_j    the context frame of block j: the real observation at the start of block j (one action chunk
         after block j - 1's), encoded on its own by the codec as a one-frame video, ``P =
         tokens_per_frame`` tokens. Block i reads CTX_j for ``i - W < j <= i`` (``W`` = ``window``):
         the present and the ``W - 1`` observations before it. At inference these are the real
         observations the policy was queried with; their keys/values are kept across control steps.
HIST_i   self-feedback only: the clean frames of time block i (``L`` latent frames): under teacher
         forcing the ground truth, at inference the block generated at the previous control step.
STATE_i  one token: the proprioceptive state at the start of block i.
VIDEO_i  the noisy video target of block i: time block ``i + video_shift``, ``L * P`` tokens.
ACTION_i ``action_horizon`` tokens, one per action step.

A layout holds the noisy blocks ``first_block .. first_block + n_blocks - 1`` and the context frames
``0 .. first_block + n_blocks - 1``. Training: ``first_block = 0`` and the clip's ``n_blocks``; one
control step: ``first_block = c - 1``, one block, ``c <= W`` context frames.

``block`` is the block index of every token (CTX_j: j). RoPE positions are in latent-frame units
(``L`` per block): CTX_j, STATE_j and ACTION_j sit at frame ``L j`` (the block's start), time block j
spans frames ``1 + L j .. L (j + 1)``; video-like tokens take their patch ``(y, x)``, state and action
tokens ``y = x = 0`` (only the temporal part of each head rotates). The action order within a chunk is
carried by the action encoder's learned step embedding. Attention sees only position differences, so
inference may shift every position by an offset (:meth:`TokenLayout.shifted`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import IntEnum

import torch

from wam.policies.world_action_model.config import WAMConfig


class Kind(IntEnum):
    CTX = 0
    HIST = 1
    STATE = 2
    VIDEO = 3
    ACTION = 4


@dataclass(frozen=True)
class TokenLayout:
    """Per-token vectors (all ``(S,) int64``) and the group sizes of one sequence."""

    kind: torch.Tensor
    block: torch.Tensor
    frame: torch.Tensor
    row: torch.Tensor
    col: torch.Tensor
    first_block: int  # index of the first noisy block
    n_blocks: int  # noisy blocks (each with its state, video and action tokens)
    n_ctx: int  # context frames: blocks 0 .. n_ctx - 1 (= first_block + n_blocks)
    n_hist: int  # HIST blocks (self-feedback: one per noisy block, else 0)
    frames_per_block: int  # latent frames L
    tokens_per_frame: int  # P
    grid: tuple[int, int]  # patch grid (rows, cols) of one latent frame
    action_horizon: int
    has_video: bool

    @property
    def size(self) -> int:
        return int(self.kind.numel())

    @property
    def n_clean(self) -> int:
        """Tokens in the clean prefix (CTX, HIST, STATE); their keys/values are cacheable."""
        return int((self.kind <= Kind.STATE).sum())

    def slices(self) -> dict[str, slice]:
        """Contiguous position of each group in the sequence."""
        p, lp = self.tokens_per_frame, self.frames_per_block * self.tokens_per_frame
        sizes = [
            ("ctx", self.n_ctx * p),
            ("hist", self.n_hist * lp),
            ("state", self.n_blocks),
            ("video", self.n_blocks * lp if self.has_video else 0),
            ("action", self.n_blocks * self.action_horizon),
        ]
        out, start = {}, 0
        for name, n in sizes:
            out[name] = slice(start, start + n)
            start += n
        return out

    def shifted(self, frames: int) -> TokenLayout:
        """The same layout with every temporal RoPE position moved by ``frames`` (same attention)."""
        return dataclasses.replace(self, frame=self.frame + frames)


def build_layout(cfg: WAMConfig, first_block: int, n_blocks: int, with_video: bool) -> TokenLayout:
    """Layout of noisy blocks ``first_block ..`` (+ ``n_blocks``) over context frames ``0 ..`` (see above)."""
    L, P = cfg.latent_frames_per_block, cfg.tokens_per_frame
    _, ph, pw = cfg.backbone.patch_size
    h, w = cfg.latent_size
    grid = (h // ph, w // pw)
    ys = torch.arange(grid[0]).repeat_interleave(grid[1])  # (P,) patch row, row-major as Wan flattens
    xs = torch.arange(grid[1]).repeat(grid[0])
    parts: list[tuple[int, int, torch.Tensor, torch.Tensor, torch.Tensor]] = []
    blocks = range(first_block, first_block + n_blocks)
    n_ctx = first_block + n_blocks

    def frames(kind: Kind, block: int, first_frame: int, n_frames: int) -> None:
        f = torch.arange(first_frame, first_frame + n_frames).repeat_interleave(P)
        parts.append((kind, block, f, ys.repeat(n_frames), xs.repeat(n_frames)))

    def points(kind: Kind, block: int, count: int, frame: int) -> None:
        z = torch.zeros(count, dtype=torch.long)
        parts.append((kind, block, z + frame, z, z))

    for j in range(n_ctx):
        frames(Kind.CTX, j, L * j, 1)
    if cfg.self_feedback:
        for i in blocks:
            frames(Kind.HIST, i, 1 + L * i, L)
    for i in blocks:
        points(Kind.STATE, i, 1, L * i)
    if with_video:
        for i in blocks:
            frames(Kind.VIDEO, i, 1 + L * (i + cfg.video_shift), L)
    for i in blocks:
        points(Kind.ACTION, i, cfg.action_horizon, L * i)

    def cat(idx: int) -> torch.Tensor:
        return torch.cat([p[idx] for p in parts]).long()

    kind = torch.cat([torch.full((p[2].numel(),), int(p[0])) for p in parts]).long()
    block = torch.cat([torch.full((p[2].numel(),), p[1]) for p in parts]).long()
    return TokenLayout(
        kind=kind,
        block=block,
        frame=cat(2),
        row=cat(3),
        col=cat(4),
        first_block=first_block,
        n_blocks=n_blocks,
        n_ctx=n_ctx,
        n_hist=n_blocks if cfg.self_feedback else 0,
        frames_per_block=L,
        tokens_per_frame=P,
        grid=grid,
        action_horizon=cfg.action_horizon,
        has_video=with_video,
    )


def training_layout(cfg: WAMConfig) -> TokenLayout:
    """The whole clip: ``n_blocks`` blocks over their ``n_blocks`` context frames."""
    return build_layout(cfg, 0, cfg.n_blocks, cfg.has_video)


def inference_layout(cfg: WAMConfig, n_ctx: int = 1, with_video: bool | None = None) -> TokenLayout:
    """One control step: ``n_ctx`` context frames (``1 <= n_ctx <= window``), one block to denoise.

    ``with_video`` defaults to ``cfg.condition``: without conditioning the action cannot read the video,
    so it need not be generated (the actions are identical either way). Conditioning variants always
    generate it.
    """
    if with_video is None:
        with_video = cfg.condition
    if cfg.condition and not with_video:
        raise ValueError("with_video=False: the action reads the video under condition=True")
    if with_video and not cfg.has_video:
        raise ValueError("with_video=True: the action-only variant has no video tokens")
    if not 1 <= n_ctx <= cfg.window:
        raise ValueError(f"n_ctx={n_ctx}: a block reads 1 .. window={cfg.window} context frames")
    return build_layout(cfg, n_ctx - 1, 1, with_video)
