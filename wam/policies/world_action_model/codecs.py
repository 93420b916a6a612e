"""Frozen video codecs: pixels ``(B, 3, T, H, W)`` in [-1, 1]  <->  latents ``(B, C, F, h, w)``.

Both follow Wan2.2's causal temporal layout ([Wan2.2]): ``T = 1 + 4 k`` frames give ``F = 1 + k`` latent
frames; the first latent frame depends on the first frame only, so one observation ``T = 1`` encodes to
the same context latent a clip starts with.

* :class:`WanVAECodec` — diffusers' ``AutoencoderKLWan`` from a local folder, frozen; latents are the
  posterior mode normalised per channel with the VAE config's ``latents_mean`` / ``latents_std`` (as the
  Wan pipelines do).
* :class:`PixelPatchCodec` — FOR TINY CPU CONFIGS ONLY: no weights, no learning; a frame is cut into
  ``p x p`` patches stacked as channels (``C = 3 p^2``) and each group of 4 frames is averaged. It lets
  the tiny demo train on 2 cores; it is no stand-in for the VAE's quality.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

import torch
import torch.nn.functional as F
from torch import nn

from wam.policies.world_action_model.config import VAE_TEMPORAL_FACTOR, WAMConfig

log = logging.getLogger(__name__)


class VideoCodec(Protocol):
    latent_channels: int
    spatial_factor: int
    temporal_factor: int

    def encode(self, video: torch.Tensor) -> torch.Tensor: ...

    def decode(self, latents: torch.Tensor) -> torch.Tensor: ...

    def to(self, *args, **kwargs) -> VideoCodec: ...


def check_video(video: torch.Tensor, name: str = "video") -> None:
    """``(B, 3, 1 + 4k, H, W)`` floating point, else a ValueError naming ``name``."""
    if video.ndim != 5 or video.shape[1] != 3 or (video.shape[2] - 1) % VAE_TEMPORAL_FACTOR:
        raise ValueError(f"{name} has shape {tuple(video.shape)}; expected (B, 3, 1 + 4k, H, W)")
    if not video.is_floating_point():
        raise ValueError(f"{name} has dtype {video.dtype}; expected floating point in [-1, 1]")


class PixelPatchCodec(nn.Module):
    """Parameter-free space-to-depth codec for tiny CPU configs only (see the module docstring)."""

    temporal_factor = VAE_TEMPORAL_FACTOR

    def __init__(self, patch: int):
        super().__init__()
        self.patch = patch
        self.spatial_factor = patch
        self.latent_channels = 3 * patch * patch

    @torch.no_grad()
    def encode(self, video: torch.Tensor) -> torch.Tensor:
        check_video(video)
        b, _, t, h, w = video.shape
        if h % self.patch or w % self.patch:
            raise ValueError(f"video frames {h}x{w} are not multiples of the codec patch {self.patch}")
        rest = video[:, :, 1:].unflatten(2, (-1, self.temporal_factor)).mean(3)
        frames = torch.cat([video[:, :, :1], rest], dim=2)  # (B, 3, F, H, W)
        f = frames.shape[2]
        x = frames.transpose(1, 2).reshape(b * f, 3, h, w)
        z = F.pixel_unshuffle(x, self.patch)  # (B F, 3 p^2, h/p, w/p)
        return z.reshape(b, f, *z.shape[1:]).transpose(1, 2).contiguous()

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        b, c, f, h, w = latents.shape
        if c != self.latent_channels:
            raise ValueError(f"latents have {c} channels; expected {self.latent_channels}")
        x = F.pixel_shuffle(latents.transpose(1, 2).reshape(b * f, c, h, w), self.patch)
        frames = x.reshape(b, f, 3, *x.shape[-2:]).transpose(1, 2)
        rest = frames[:, :, 1:].repeat_interleave(self.temporal_factor, dim=2)
        return torch.cat([frames[:, :, :1], rest], dim=2).clamp(-1, 1)


class WanVAECodec(nn.Module):
    """Frozen ``AutoencoderKLWan`` with the Wan pipelines' per-channel latent normalisation."""

    temporal_factor = VAE_TEMPORAL_FACTOR

    def __init__(self, vae: nn.Module, where: str = "vae"):
        super().__init__()
        cfg = vae.config
        self.vae = vae.eval().requires_grad_(False)
        self.latent_channels = int(cfg.z_dim)
        self.spatial_factor = int(cfg.scale_factor_spatial)
        if len(cfg.latents_mean) != cfg.z_dim or len(cfg.latents_std) != cfg.z_dim:
            raise ValueError(
                f"{where}: latents_mean/latents_std have {len(cfg.latents_mean)}/"
                f"{len(cfg.latents_std)} entries; expected z_dim={cfg.z_dim}"
            )
        self.register_buffer("mean", torch.tensor(cfg.latents_mean).view(1, -1, 1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(cfg.latents_std).view(1, -1, 1, 1, 1), persistent=False)

    @classmethod
    def from_pretrained(cls, folder: str | Path, dtype: torch.dtype = torch.float32) -> WanVAECodec:
        from diffusers import AutoencoderKLWan

        folder = Path(folder)
        if not (folder / "config.json").is_file():
            raise FileNotFoundError(f"no AutoencoderKLWan config at {folder / 'config.json'}")
        vae = AutoencoderKLWan.from_pretrained(folder, torch_dtype=dtype)
        return cls(vae, where=str(folder))

    @torch.no_grad()
    def encode(self, video: torch.Tensor) -> torch.Tensor:
        check_video(video)
        x = video.to(dtype=self.vae.dtype)
        z = self.vae.encode(x).latent_dist.mode()
        return ((z.float() - self.mean) / self.std).to(video.dtype)

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        z = latents.float() * self.std + self.mean
        return self.vae.decode(z.to(self.vae.dtype)).sample.float()


def build_codec(cfg: WAMConfig, dtype: torch.dtype = torch.float32) -> nn.Module:
    """The frozen codec ``cfg`` names; checks its channels and spatial factor against the backbone."""
    if cfg.codec == "pixel_patch":
        return PixelPatchCodec(cfg.pixel_patch)
    if cfg.components_path is None:
        raise ValueError("codec 'wan_vae' needs components_path (a diffusers Wan folder with vae/)")
    folder = Path(cfg.components_path) / "vae"
    codec = WanVAECodec.from_pretrained(folder, dtype=dtype)
    if codec.latent_channels != cfg.backbone.in_channels:
        raise ValueError(
            f"{folder}: VAE z_dim={codec.latent_channels} does not match the backbone's in_channels="
            f"{cfg.backbone.in_channels}; expected a VAE with z_dim={cfg.backbone.in_channels}"
        )
    if codec.spatial_factor != cfg.spatial_factor:
        raise ValueError(
            f"{folder}: VAE scale_factor_spatial={codec.spatial_factor}; the model config "
            f"assumes {cfg.spatial_factor} (Wan2.2 VAE)"
        )
    log.info("loaded frozen AutoencoderKLWan from %s (z_dim=%d)", folder, codec.latent_channels)
    return codec
