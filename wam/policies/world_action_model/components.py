"""The model's frozen components (video codec, text encoder), held outside the module tree.

They are not submodules of :class:`~.model.WorldActionModel`, so they are not in its
``state_dict`` (a checkpoint holds only trained weights), not wrapped or broadcast by DDP / DeepSpeed,
and not seen by the optimizer. They are built on first use from the model config (a pretrained VAE /
UMT5 from ``components_path``, or the tiny parameter-free stand-ins), kept in eval mode with
``requires_grad=False``, and moved to the device they are used on. The text encoder stays on
``text_device`` (CPU by default: each instruction is encoded once and cached, so a 5.7 B UMT5 never needs
GPU memory).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from wam.policies.world_action_model.codecs import build_codec
from wam.policies.world_action_model.config import WAMConfig
from wam.policies.world_action_model.text import TextEmbeddingCache, build_text_encoder


class FrozenComponents:
    def __init__(
        self, cfg: WAMConfig, text_device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
    ):
        self.cfg = cfg
        self.text_device = torch.device(text_device)
        self.dtype = dtype
        self._codec: nn.Module | None = None
        self._text: TextEmbeddingCache | None = None

    def codec(self, device: torch.device) -> nn.Module:
        """The codec on ``device`` (built on first use)."""
        if self._codec is None:
            self._codec = build_codec(self.cfg, dtype=self.dtype)
        if _device_of(self._codec) not in (None, device):
            self._codec.to(device)
        self._codec_device = device
        return self._codec

    def text(self) -> TextEmbeddingCache:
        """The cached text encoder on ``text_device`` (built on first use)."""
        if self._text is None:
            self._text = TextEmbeddingCache(
                build_text_encoder(self.cfg, dtype=self.dtype).to(self.text_device)
            )
        return self._text

    def use(self, codec: nn.Module | None = None, text_encoder: nn.Module | None = None) -> None:
        """Use these modules instead of building them from the config (e.g. random-initialised stand-ins
        of the pretrained VAE / UMT5 for benchmarks: no pretrained files are needed)."""
        if codec is not None:
            self._codec = codec.eval().requires_grad_(False)
        if text_encoder is not None:
            self._text = TextEmbeddingCache(text_encoder.eval().requires_grad_(False))

    def modules(self) -> dict[str, nn.Module]:
        """Name -> frozen module, building them if needed."""
        return {
            "codec": self.codec(getattr(self, "_codec_device", torch.device("cpu"))),
            "text_encoder": self.text().encoder,
        }


def _device_of(module: nn.Module) -> torch.device | None:
    for t in module.parameters():
        return t.device
    for t in module.buffers():
        return t.device
    return None


def check_component_configs(cfg: WAMConfig) -> None:
    """Read the VAE / text-encoder ``config.json`` under ``components_path`` and check their widths."""
    if cfg.components_path is None:
        return
    root = Path(cfg.components_path)
    if cfg.codec == "wan_vae" and (root / "vae" / "config.json").is_file():
        z = json.loads((root / "vae" / "config.json").read_text()).get("z_dim")
        if z != cfg.backbone.in_channels:
            raise ValueError(
                f"{root / 'vae' / 'config.json'}: z_dim={z} latent channels, but the backbone "
                f"expects in_channels={cfg.backbone.in_channels}"
            )
    if cfg.text_encoder == "umt5" and (root / "text_encoder" / "config.json").is_file():
        d = json.loads((root / "text_encoder" / "config.json").read_text()).get("d_model")
        if d != cfg.backbone.text_dim:
            raise ValueError(
                f"{root / 'text_encoder' / 'config.json'}: d_model={d}, but the backbone "
                f"expects text_dim={cfg.backbone.text_dim}"
            )
