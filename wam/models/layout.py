"""Token layout of one sequence: what each token is (kind, block) and where it sits (RoPE position).

Order (clean tokens first, so the cacheable prefix is contiguous)::

    [ CTX | HIST_0 .. HIST_m-1 | STATE_0 .. STATE_n-1 | VIDEO_0 .. VIDEO_n-1 | ACTION_0 .. ACTION_n-1 ]
      -------------- clean (tau = 1) --------------   ------------ noisy (denoised) -------------

CTX      one latent frame (the current observation), ``P = tokens_per_frame`` tokens.
HIST_j   the clean ground-truth latent frames of time block j (teacher forcing); under self-feedback
         HIST_i is also the "fed-back" block that action block i reads (at inference: the block
         generated at the previous control step).
STATE_i  one token: the proprioceptive state at the start of block i.
VIDEO_i  the noisy video target of action block i: time block ``i + video_shift``, ``L * P`` tokens.
ACTION_i ``action_horizon`` tokens, one per action step.

``block`` is the action-block index for STATE/VIDEO/ACTION, the time-block index for HIST, and -1 for
CTX. RoPE positions: video-like tokens use their latent frame ``f`` and patch ``(y, x)``; a time block j
spans frames ``1 + L j .. L (j + 1)``. STATE_i and ACTION_i sit at frame ``L i`` (the frame where block i
starts; CTX is frame 0) with ``y = x = 0``, which rotates only the temporal part of each head.
The action order within a chunk is carried by the action encoder's learned step embedding.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import torch

from wam.models.config import WAMConfig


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
    n_blocks: int
    n_hist: int  # number of HIST blocks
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
            ("ctx", p),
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


def build_layout(cfg: WAMConfig, n_blocks: int, n_hist: int, with_video: bool) -> TokenLayout:
    """Layout with ``n_blocks`` action blocks, ``n_hist`` clean history blocks and optional video."""
    L, P = cfg.latent_frames_per_block, cfg.tokens_per_frame
    _, ph, pw = cfg.backbone.patch_size
    h, w = cfg.latent_size
    grid = (h // ph, w // pw)
    ys = torch.arange(grid[0]).repeat_interleave(grid[1])  # (P,) patch row, row-major as Wan flattens
    xs = torch.arange(grid[1]).repeat(grid[0])
    parts: list[tuple[int, int, torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def frames(kind: Kind, block: int, first_frame: int, n_frames: int) -> None:
        f = torch.arange(first_frame, first_frame + n_frames).repeat_interleave(P)
        parts.append((kind, block, f, ys.repeat(n_frames), xs.repeat(n_frames)))

    def points(kind: Kind, block: int, count: int, frame: int) -> None:
        z = torch.zeros(count, dtype=torch.long)
        parts.append((kind, block, z + frame, z, z))

    frames(Kind.CTX, -1, 0, 1)
    for j in range(n_hist):
        frames(Kind.HIST, j, 1 + L * j, L)
    for i in range(n_blocks):
        points(Kind.STATE, i, 1, L * i)
    if with_video:
        for i in range(n_blocks):
            frames(Kind.VIDEO, i, 1 + L * (i + cfg.video_shift), L)
    for i in range(n_blocks):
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
        n_blocks=n_blocks,
        n_hist=n_hist,
        frames_per_block=L,
        tokens_per_frame=P,
        grid=grid,
        action_horizon=cfg.action_horizon,
        has_video=with_video,
    )


def training_layout(cfg: WAMConfig) -> TokenLayout:
    """The whole clip: ``n_blocks`` blocks; history = every time block that precedes some video target."""
    n_hist = cfg.n_blocks - 1 + cfg.video_shift if cfg.has_video else 0
    return build_layout(cfg, cfg.n_blocks, n_hist, cfg.has_video)


def inference_layout(cfg: WAMConfig, with_video: bool | None = None) -> TokenLayout:
    """One control step: CTX (+ the fed-back block under self-feedback), one block to denoise.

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
    return build_layout(cfg, 1, cfg.video_shift, with_video)
