"""Frozen text encoders: instructions -> ``(B, text_len, text_dim)`` states, cached per instruction.

* :class:`UMT5TextEncoder` — transformers' ``UMT5EncoderModel`` ([UMT5]) and its tokenizer from a local Wan
  folder (``text_encoder/``, ``tokenizer/``), as the Wan pipelines use them: pad/truncate to
  ``text_len`` tokens, states past each prompt's length set to zero.
* :class:`ByteTextEncoder` — FOR TINY CPU CONFIGS ONLY: UTF-8 bytes looked up in a fixed random table
  (drawn from a seeded CPU generator, so identical on every machine) plus a sinusoidal position code;
  no weights to ship, no learning. The backbone's trainable text projection does the rest.

:class:`TextEmbeddingCache` wraps either: each distinct instruction is encoded once and kept (LIBERO has
40 instructions), on the device and in the dtype asked for.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import torch
from torch import nn

from wam.policies.world_action_model.config import WAMConfig

log = logging.getLogger(__name__)


class ByteTextEncoder(nn.Module):
    """Parameter-free byte-level text features for tiny CPU configs only (see the module docstring)."""

    def __init__(self, text_dim: int, text_len: int, seed: int = 0):
        super().__init__()
        self.text_dim, self.text_len = text_dim, text_len
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("table", torch.randn(256, text_dim, generator=g), persistent=False)
        pos = torch.arange(text_len, dtype=torch.float32)[:, None]
        freq = torch.exp(-math.log(10_000.0) * torch.arange(0, text_dim, 2).float() / text_dim)
        pe = torch.zeros(text_len, text_dim)
        pe[:, 0::2] = torch.sin(pos * freq)
        pe[:, 1::2] = torch.cos(pos * freq)[:, : text_dim // 2]
        self.register_buffer("position", pe, persistent=False)

    @torch.no_grad()
    def encode(self, texts: list[str]) -> torch.Tensor:
        out = torch.zeros(len(texts), self.text_len, self.text_dim, device=self.table.device)
        for i, text in enumerate(texts):
            ids = torch.tensor(
                list(text.encode("utf-8"))[: self.text_len], dtype=torch.long, device=self.table.device
            )
            out[i, : ids.numel()] = self.table[ids] + self.position[: ids.numel()]
        return out


class UMT5TextEncoder(nn.Module):
    """Frozen UMT5 encoder + tokenizer from ``folder/text_encoder`` and ``folder/tokenizer``."""

    def __init__(self, encoder: nn.Module, tokenizer, text_len: int):
        super().__init__()
        self.encoder = encoder.eval().requires_grad_(False)
        self.tokenizer = tokenizer
        self.text_len = text_len
        self.text_dim = int(encoder.config.d_model)

    @classmethod
    def from_pretrained(
        cls, folder: str | Path, text_len: int, dtype: torch.dtype = torch.float32
    ) -> UMT5TextEncoder:
        from transformers import AutoTokenizer, UMT5EncoderModel

        folder = Path(folder)
        for sub in ("text_encoder", "tokenizer"):
            if not (folder / sub).is_dir():
                raise FileNotFoundError(f"{folder / sub} is missing (expected a diffusers Wan folder layout)")
        tokenizer = AutoTokenizer.from_pretrained(folder / "tokenizer")
        encoder = UMT5EncoderModel.from_pretrained(folder / "text_encoder", dtype=dtype)
        return cls(encoder, tokenizer, text_len)

    @torch.no_grad()
    def encode(self, texts: list[str]) -> torch.Tensor:
        dev = next(self.encoder.parameters()).device
        tok = self.tokenizer(
            texts,
            padding="max_length",
            max_length=self.text_len,
            truncation=True,
            add_special_tokens=True,
            return_attention_mask=True,
            return_tensors="pt",
        )
        ids, mask = tok.input_ids.to(dev), tok.attention_mask.to(dev)
        states = self.encoder(ids, attention_mask=mask).last_hidden_state.float()
        return states * mask[..., None].to(states.dtype)  # zero past each prompt, as Wan's pipelines do


class TextEmbeddingCache:
    """``texts -> (B, text_len, text_dim)``; each distinct instruction is encoded once."""

    def __init__(self, encoder: nn.Module):
        self.encoder = encoder
        self._cache: dict[str, torch.Tensor] = {}

    def __len__(self) -> int:
        return len(self._cache)

    def __call__(self, texts: list[str], device: torch.device | str, dtype: torch.dtype) -> torch.Tensor:
        missing = sorted({t for t in texts if t not in self._cache})
        if missing:
            for text, emb in zip(missing, self.encoder.encode(missing), strict=True):
                self._cache[text] = emb
        return torch.stack([self._cache[t] for t in texts]).to(device=device, dtype=dtype)

    def to(self, device: torch.device | str) -> TextEmbeddingCache:
        self.encoder.to(device)
        self._cache = {k: v.to(device) for k, v in self._cache.items()}
        return self


def build_text_encoder(cfg: WAMConfig, dtype: torch.dtype = torch.float32) -> nn.Module:
    """The frozen text encoder ``cfg`` names; checks its width against the backbone's ``text_dim``."""
    if cfg.text_encoder == "byte":
        return ByteTextEncoder(cfg.backbone.text_dim, cfg.text_len)
    if cfg.components_path is None:
        raise ValueError(
            "text_encoder 'umt5' needs components_path (a Wan folder with text_encoder/, tokenizer/)"
        )
    enc = UMT5TextEncoder.from_pretrained(cfg.components_path, cfg.text_len, dtype=dtype)
    if enc.text_dim != cfg.backbone.text_dim:
        raise ValueError(
            f"{cfg.components_path}/text_encoder: d_model={enc.text_dim} does not match the "
            f"backbone's text_dim={cfg.backbone.text_dim}"
        )
    log.info("loaded frozen UMT5 encoder from %s/text_encoder", cfg.components_path)
    return enc
