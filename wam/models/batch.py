"""The WAM training batch, the contract between ``data.clips`` (which produces it) and
:meth:`WorldActionModel.compute_loss` (which consumes it): checks, masks, and an example.

Keys (B samples, n = ``n_blocks``, H_a = ``action_horizon``, T = ``video_frames``, F = ``latent_frames``):

  video        (B, 3, T, H, W) float in [-1, 1], views side by side    (optional when latents are given)
  video_mask   (B, T) bool, True = real frame                           (optional: all real)
  latents      (B, C, F, h, w) float, pre-encoded by the model's codec   (optional)
  latent_mask  (B, F) bool                                               (optional: from video_mask)
  state        (B, n, 8) float, normalised
  actions      (B, n, H_a, 7) float, normalised
  action_mask  (B, n, H_a) bool, True = real action
  task         list of B instruction strings
  advantage    (B,) float in {0, 1}, stage-advantage indicator  (optional; with advantage_mask (B,) bool)

By default T = 1 + 4 blocks x 8 frames = 33, views 160 x 320 (agentview left, wrist right), H_a = 24;
the clip's timing (which observation each frame and state is) is :mod:`data.clips`'. Self-feedback
has one video block more than action blocks (its video target runs one block ahead). Padded steps and
frames (``action_mask`` / ``latent_mask`` False, a clip past its episode's end) are out of the losses
and removed as attention keys per sample (:func:`wam.models.masks.key_validity`,
:func:`~wam.models.masks.mask_padded_keys`), so a padded value never reaches a real token.

The action-only variant reads only the context frame, so it also accepts T = 1 (F = 1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from wam.models.config import VAE_TEMPORAL_FACTOR, WAMConfig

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
    if "latents" in batch and batch["latents"] is not None:
        f = _frames(batch["latents"], 2, cfg.latent_frames, cfg, "latents", "latent_frames")
        lh, lw = cfg.latent_size
        check_tensor(
            batch,
            "latents",
            [("B", b), ("C", cfg.backbone.in_channels), ("latent_frames", f), ("h", lh), ("w", lw)],
            "float",
            device,
        )
        if batch.get("latent_mask") is not None:
            check_tensor(batch, "latent_mask", [("B", b), ("latent_frames", f)], "bool", device)
    elif "video" in batch:
        t = _frames(batch["video"], 2, cfg.video_frames, cfg, "video", "video_frames")
        hh, ww = cfg.image_size
        check_tensor(batch, "video", [("B", b), ("3", 3), ("T", t), ("H", hh), ("W", ww)], "float", device)
        if batch.get("video_mask") is not None:
            check_tensor(batch, "video_mask", [("B", b), ("T", t)], "bool", device)
    else:
        raise KeyError("batch needs 'video' (B, 3, T, H, W) or 'latents' (B, C, F, h, w)")
    return b


def _frames(x: Any, axis: int, full: int, cfg: WAMConfig, key: str, what: str) -> int:
    """The frame count to expect: the full clip, or 1 (context only) for the action-only variant."""
    got = x.shape[axis] if isinstance(x, torch.Tensor) and x.ndim > axis else None
    if not cfg.has_video and got == 1:
        return 1
    if got is not None and got != full:
        extra = " (or 1 for the action-only variant)" if not cfg.has_video else ""
        raise ValueError(
            f"batch[{key!r}] has {got} frames on axis {axis}; expected {what}={full}{extra} "
            f"for n_blocks={cfg.n_blocks}, self_feedback={cfg.self_feedback}"
        )
    return full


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
    last latent frames are marked unreal), so masking is exercised.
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
        batch["latents"] = torch.randn(b, cfg.backbone.in_channels, cfg.latent_frames, lh, lw, generator=g)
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
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
    """Cut a clip's latents ``(B, C, F, h, w)`` into context, clean history and video targets.

    Time block j is latent frames ``1 + L j .. L (j + 1)``. Returns ``ctx (B, C, 1, h, w)``; history =
    time blocks ``0 .. n_hist - 1`` ``(B, C, n_hist L, h, w)``; targets = time blocks ``s .. s + n - 1``
    (``s`` = 1 under self-feedback: the video target runs one block ahead of the action) with their
    ``(B, n L)`` validity. History and targets are None for the action-only variant.
    """
    ctx = latents[:, :, :1]
    if not cfg.has_video:
        return ctx, None, None, None
    L, n, s = cfg.latent_frames_per_block, cfg.n_blocks, cfg.video_shift
    n_hist = n - 1 + s
    hist = latents[:, :, 1 : 1 + n_hist * L] if n_hist else None
    target = latents[:, :, 1 + s * L : 1 + (s + n) * L]
    return ctx, hist, target, latent_mask[:, 1 + s * L : 1 + (s + n) * L]
