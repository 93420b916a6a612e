"""The WAM training batch, the contract between ``data.clips`` (which produces it) and
:meth:`WorldActionModel.compute_loss` (which consumes it): checks, masks, and an example.

Keys (B samples, n = ``n_blocks``, H_a = ``action_horizon``, T = ``video_frames``, F = ``latent_frames``):

  video            (B, 3, T, H, W) float in [-1, 1], views side by side  (optional when latents are given)
  video_mask       (B, T) bool, True = real frame                         (optional: all real)
  context_latents  (B, C, n, h, w) float: each block's context frame (the observation at its start,
                   video frame ``frames_per_block * i``) encoded on its own  (optional, with ``latents``)
  context_mask     (B, n) bool                                             (optional: all real)
  latents          (B, C, F, h, w) float, the clip pre-encoded by the codec (optional; not needed by
                   the action-only variant, which has no video tokens)
  latent_mask      (B, F) bool                                             (optional: from video_mask)
  text             (B, text_len, text_dim) float: pre-computed text-encoder states (optional: the
                   frozen encoder encodes ``task``)
  state            (B, n, 8) float, normalised
  actions          (B, n, H_a, 7) float, normalised
  action_mask      (B, n, H_a) bool, True = real action
  task             list of B instruction strings
  advantage        (B, n_blocks) float in {0, 1}, each block's stage-advantage indicator (or (B,), one for
                   the clip; optional; with advantage_mask of the same shape, bool)

A pre-encoded batch always holds ``context_latents`` (``latents`` without them is refused); the
action-only variant needs only ``context_latents``.

By default T = 1 + 4 blocks x 8 frames = 33, views 160 x 320 (agentview left, wrist right), H_a = 24;
the clip's timing (which observation each frame and state is) is :mod:`data.clips`'. Self-feedback
has one video block more than action blocks (its video target runs one block ahead). Padded steps and
frames (``action_mask`` / ``latent_mask`` / ``context_mask`` False, a clip past its episode's end) are
out of the losses and removed as attention keys per sample (:func:`~.masks.key_validity`,
:func:`~.masks.mask_padded_keys`), so a padded value never reaches a real token.

Block i's context frame (what its state, action and video tokens read, with the ``window - 1``
context frames before it) is the clip's video frame ``frames_per_block * i``: with the data's
``frame_stride * frames_per_block == action_horizon`` (checked by the WAM task) that is the
observation at the block's first action step, i.e. what the policy is queried with at inference.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from wam.policies.world_action_model.config import VAE_TEMPORAL_FACTOR, WAMConfig

EXAMPLE_TASKS = (
    "pick up the black bowl between the plate and the ramekin and place it on the plate",
    "put both the alphabet soup and the tomato sauce in the basket",
    "open the middle drawer of the cabinet",
    "turn on the stove and put the moka pot on it",
)


def _fmt(dims: Sequence[tuple[str, int | None]]) -> str:
    return "(" + ", ".join(name if size is None else f"{name}={size}" for name, size in dims) + ")"


def check_tensor(
    batch: Mapping[str, Any],
    key: str,
    dims: Sequence[tuple[str, int | None]],
    kind: str,
    device: torch.device | None = None,
) -> torch.Tensor:
    """``batch[key]`` must be a tensor of sizes ``dims`` (None = any), dtype kind ``float`` or ``bool``."""
    if key not in batch:
        raise KeyError(f"batch is missing {key!r}; expected a tensor of shape {_fmt(dims)}")
    x = batch[key]
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"batch[{key!r}] is a {type(x).__name__}; expected a tensor of shape {_fmt(dims)}")
    if x.ndim != len(dims) or any(s is not None and x.shape[i] != s for i, (_, s) in enumerate(dims)):
        raise ValueError(f"batch[{key!r}] has shape {tuple(x.shape)}; expected {_fmt(dims)}")
    if kind == "float" and not x.is_floating_point():
        raise ValueError(f"batch[{key!r}] has dtype {x.dtype}; expected a floating-point tensor")
    if kind == "bool" and x.dtype != torch.bool:
        raise ValueError(f"batch[{key!r}] has dtype {x.dtype}; expected torch.bool")
    if device is not None and x.device.type != device.type:
        raise ValueError(
            f"batch[{key!r}] is on {x.device} but the model is on {device}; move the batch first"
        )
    return x


def batch_size(batch: Mapping[str, Any]) -> int:
    for key in ("state", "actions"):
        if isinstance(batch.get(key), torch.Tensor):
            return int(batch[key].shape[0])
    raise KeyError("batch has neither 'state' nor 'actions'")


def check_batch(batch: Mapping[str, Any], cfg: WAMConfig, device: torch.device | None = None) -> int:
    """Validate ``batch`` against ``cfg``; returns B. Errors name the key and the expected shape."""
    b = batch_size(batch)
    n, h = cfg.n_blocks, cfg.action_horizon
    check_tensor(batch, "state", [("B", b), ("n_blocks", n), ("state_dim", cfg.state_dim)], "float", device)
    check_tensor(
        batch,
        "actions",
        [("B", b), ("n_blocks", n), ("action_horizon", h), ("action_dim", cfg.action_dim)],
        "float",
        device,
    )
    check_tensor(batch, "action_mask", [("B", b), ("n_blocks", n), ("action_horizon", h)], "bool", device)
    tasks = batch.get("task")
    if not isinstance(tasks, (list, tuple)) or len(tasks) != b or not all(isinstance(t, str) for t in tasks):
        raise ValueError(f"batch['task'] must be a list of {b} instruction strings, got {tasks!r:.80}")
    if batch.get("context_latents") is not None:
        lh, lw = cfg.latent_size
        c = cfg.backbone.in_channels
        check_tensor(
            batch,
            "context_latents",
            [("B", b), ("C", c), ("n_blocks", n), ("h", lh), ("w", lw)],
            "float",
            device,
        )
        if batch.get("context_mask") is not None:
            check_tensor(batch, "context_mask", [("B", b), ("n_blocks", n)], "bool", device)
        if cfg.has_video:
            if batch.get("latents") is None:
                raise KeyError(
                    "batch has 'context_latents' but no 'latents' (B, C, F, h, w): the "
                    f"{cfg.variant} variant needs the clip's video latents for its video tokens"
                )
            check_tensor(
                batch,
                "latents",
                [("B", b), ("C", c), ("latent_frames", cfg.latent_frames), ("h", lh), ("w", lw)],
                "float",
                device,
            )
            if batch.get("latent_mask") is not None:
                check_tensor(
                    batch, "latent_mask", [("B", b), ("latent_frames", cfg.latent_frames)], "bool", device
                )
    elif batch.get("latents") is not None:
        raise KeyError(
            "batch has 'latents' but no 'context_latents' (B, C, n_blocks, h, w): pre-encoded batches "
            "need each block's context frame encoded on its own (batch.encode_context_frames)"
        )
    elif "video" in batch:
        hh, ww = cfg.image_size
        check_tensor(batch, "video", [("B", b), ("3", 3), ("T", None), ("H", hh), ("W", ww)], "float", device)
        t = batch["video"].shape[2]
        if t != cfg.video_frames:
            raise ValueError(
                f"batch['video'] has {t} frames on axis 2; expected video_frames={cfg.video_frames} "
                f"for n_blocks={cfg.n_blocks}, self_feedback={cfg.self_feedback}"
            )
        if batch.get("video_mask") is not None:
            check_tensor(batch, "video_mask", [("B", b), ("T", t)], "bool", device)
    else:
        raise KeyError("batch needs 'video' (B, 3, T, H, W) or 'context_latents' (B, C, n, h, w) + 'latents'")
    if batch.get("text") is not None:
        check_tensor(
            batch,
            "text",
            [("B", b), ("text_len", cfg.text_len), ("text_dim", cfg.backbone.text_dim)],
            "float",
            device,
        )
    return b


def context_frame_index(cfg: WAMConfig) -> list[int]:
    """Video-frame indices of the clip's context frames: ``frames_per_block * i`` for each block i."""
    return [cfg.frames_per_block * i for i in range(cfg.n_blocks)]


def context_frames(video: torch.Tensor, cfg: WAMConfig) -> torch.Tensor:
    """``(B, 3, T, H, W)`` clip -> ``(B, n, 3, 1, H, W)``: each block's context frame as a one-frame video."""
    return video[:, :, context_frame_index(cfg)].transpose(1, 2)[:, :, :, None]


def latent_mask_from_video_mask(video_mask: torch.Tensor) -> torch.Tensor:
    """``(B, 1 + 4k)`` frame mask -> ``(B, 1 + k)``: a latent frame is real iff all its frames are."""
    first = video_mask[:, :1]
    rest = video_mask[:, 1:].unflatten(1, (-1, VAE_TEMPORAL_FACTOR)).all(dim=2)
    return torch.cat([first, rest], dim=1)


def make_example_batch(
    cfg: WAMConfig,
    batch_size: int,
    generator: torch.Generator | None = None,
    with_latents: bool = False,
    device: torch.device | str = "cpu",
) -> dict[str, Any]:
    """A correctly shaped random batch for ``cfg`` (video or pre-encoded latents).

    The last sample's final block is half padding (its actions past step H_a / 2 and, with video, its
    last latent frames are marked unreal), so masking is exercised. With ``with_latents`` the batch
    holds ``context_latents`` (and ``latents`` when the variant has video tokens) instead of ``video``.
    """
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    b, n, h = batch_size, cfg.n_blocks, cfg.action_horizon
    batch: dict[str, Any] = {
        "state": torch.rand(b, n, cfg.state_dim, generator=g) * 2 - 1,
        "actions": torch.rand(b, n, h, cfg.action_dim, generator=g) * 2 - 1,
        "action_mask": torch.ones(b, n, h, dtype=torch.bool),
        "task": [EXAMPLE_TASKS[i % len(EXAMPLE_TASKS)] for i in range(b)],
    }
    batch["action_mask"][-1, -1, h // 2 :] = False
    if with_latents:
        lh, lw = cfg.latent_size
        c = cfg.backbone.in_channels
        batch["context_latents"] = torch.randn(b, c, n, lh, lw, generator=g)
        batch["context_mask"] = torch.ones(b, n, dtype=torch.bool)
        if cfg.has_video:
            batch["latents"] = torch.randn(b, c, cfg.latent_frames, lh, lw, generator=g)
            batch["latent_mask"] = torch.ones(b, cfg.latent_frames, dtype=torch.bool)
            batch["latent_mask"][-1, -1] = False
    else:
        hh, ww = cfg.image_size
        batch["video"] = torch.rand(b, 3, cfg.video_frames, hh, ww, generator=g) * 2 - 1
        batch["video_mask"] = torch.ones(b, cfg.video_frames, dtype=torch.bool)
        batch["video_mask"][-1, -VAE_TEMPORAL_FACTOR:] = False
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def split_clip(
    latents: torch.Tensor, latent_mask: torch.Tensor, cfg: WAMConfig
) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor]:
    """Cut a clip's latents ``(B, C, F, h, w)`` into the clean HIST blocks and the video targets.

    Time block j is latent frames ``1 + L j .. L (j + 1)``. Returns the history = time blocks
    ``0 .. n - 1`` ``(B, C, n L, h, w)`` under self-feedback (else None); the targets = time blocks
    ``s .. s + n - 1`` (``s`` = 1 under self-feedback: the video target runs one block ahead of the
    action) ``(B, C, n L, h, w)`` with their ``(B, n L)`` validity.
    """
    if not cfg.has_video:
        raise ValueError("split_clip: the action-only variant has no video tokens")
    L, n, s = cfg.latent_frames_per_block, cfg.n_blocks, cfg.video_shift
    hist = latents[:, :, 1 : 1 + n * L] if cfg.self_feedback else None
    target = latents[:, :, 1 + s * L : 1 + (s + n) * L]
    return hist, target, latent_mask[:, 1 + s * L : 1 + (s + n) * L]
