"""Run diffusers' ``WanTransformer3DModel`` over an arbitrary token sequence, with a mask and a KV cache.

The stock ``WanTransformerBlock.forward`` calls self-attention with the mask fixed to ``None`` and has no
key/value cache, so this module holds a block forward of its own over each block's own weights
(``norm1``/``attn1``/``norm2``/``attn2``/``norm3``/``ffn``/``scale_shift_table``): the same arithmetic as
diffusers 0.43's block and ``WanAttnProcessor`` (``tests/test_wam_backbone.py`` checks it against the
stock block and the stock model forward), plus

* a boolean self-attention mask ``(S_q, S_k)`` (True = may attend), passed to SDPA;
* per-token timesteps ``(B, S)`` (Wan's 0 = clean .. 1000 = noise), embedded once per distinct value;
* RoPE for arbitrary per-token positions ``(frame, row, col)`` taken from the model's own rotary tables;
* an optional key/value prefix per layer (the clean tokens, computed once per control step) and
  precomputed text keys/values per layer (computed once per instruction).

Shapes: B batch, S tokens, D = heads x head_dim hidden size, L text tokens.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from diffusers import WanTransformer3DModel
from diffusers.models.transformers.transformer_wan import WanAttention, WanTransformerBlock
from torch.utils.checkpoint import checkpoint

KV = tuple[torch.Tensor, torch.Tensor]  # (B, S, heads, head_dim) keys and values


@dataclass
class Rope:
    """Per-token rotary factors, ``(1, S, 1, head_dim / 2)`` each, in the rotary tables' dtype."""

    cos: torch.Tensor
    sin: torch.Tensor


def rope_for_positions(
    wan: WanTransformer3DModel, frame: torch.Tensor, row: torch.Tensor, col: torch.Tensor
) -> Rope:
    """Wan's 3-D RoPE at the given ``(S,)`` integer positions (frame, patch row, patch col).

    Same tables and split as ``WanRotaryPosEmbed.forward``; a position of 0 is the identity rotation.
    """
    rope = wan.rope
    limit = rope.max_seq_len
    for name, pos in (("frame", frame), ("row", row), ("col", col)):
        if pos.numel() and (int(pos.min()) < 0 or int(pos.max()) >= limit):
            raise ValueError(f"RoPE {name} positions must lie in [0, {limit}); got up to {int(pos.max())}")
    split = [rope.t_dim, rope.h_dim, rope.w_dim]
    cos_t, cos_h, cos_w = rope.freqs_cos.split(split, dim=1)
    sin_t, sin_h, sin_w = rope.freqs_sin.split(split, dim=1)
    dev = rope.freqs_cos.device
    frame, row, col = frame.to(dev), row.to(dev), col.to(dev)
    cos = torch.cat([cos_t[frame], cos_h[row], cos_w[col]], dim=-1)
    sin = torch.cat([sin_t[frame], sin_h[row], sin_w[col]], dim=-1)
    return Rope(cos=cos[None, :, None, 0::2], sin=sin[None, :, None, 1::2])


def apply_rope(x: torch.Tensor, rope: Rope) -> torch.Tensor:
    """Rotate ``(B, S, heads, head_dim)`` by interleaved pairs, as Wan's attention processor does."""
    x1, x2 = x.unflatten(-1, (-1, 2)).unbind(-1)
    c, s = rope.cos.to(x.device), rope.sin.to(x.device)
    return torch.stack([x1 * c - x2 * s, x1 * s + x2 * c], dim=-1).flatten(-2).type_as(x)


def time_embedding(
    wan: WanTransformer3DModel, timestep: torch.Tensor, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-token Wan timesteps ``(B, S)`` -> ``temb (B, S, D)`` and block modulation ``(B, S, 6, D)``.

    Only the distinct values are embedded (a sequence holds a handful: clean tokens and one level per
    noisy block), then gathered back per token.
    """
    ce = wan.condition_embedder
    values, index = torch.unique(timestep.reshape(-1), return_inverse=True)
    t = ce.timesteps_proj(values)
    emb_dtype = next(iter(ce.time_embedder.parameters())).dtype
    if t.dtype != emb_dtype:
        t = t.to(emb_dtype)
    temb = ce.time_embedder(t).to(dtype)
    proj = ce.time_proj(ce.act_fn(temb))
    b, s = timestep.shape
    index = index.view(b, s)  # F.embedding: a gather whose CPU backward is deterministic (indexing's is not)
    return F.embedding(index, temb), F.embedding(index, proj).unflatten(-1, (6, -1))


def embed_text(wan: WanTransformer3DModel, text: torch.Tensor) -> torch.Tensor:
    """Text-encoder states ``(B, L, text_dim)`` -> ``(B, L, D)`` through the backbone's text projection."""
    return wan.condition_embedder.text_embedder(text)


def patchify(wan: WanTransformer3DModel, latents: torch.Tensor) -> torch.Tensor:
    """``(B, C, F, h, w)`` latents -> ``(B, F * h/ph * w/pw, D)`` tokens (frame-major, row-major)."""
    return wan.patch_embedding(latents).flatten(2).transpose(1, 2).contiguous()


def unpatchify(
    wan: WanTransformer3DModel, x: torch.Tensor, frames: int, grid: tuple[int, int]
) -> torch.Tensor:
    """``(B, frames * gh * gw, C * ph * pw)`` projected tokens -> ``(B, C, frames, gh * ph, gw * pw)``."""
    p_t, p_h, p_w = wan.config.patch_size
    b = x.shape[0]
    x = x.reshape(b, frames, grid[0], grid[1], p_t, p_h, p_w, -1)
    x = x.permute(0, 7, 1, 4, 2, 5, 3, 6)
    return x.flatten(6, 7).flatten(4, 5).flatten(2, 3)


def _heads(attn: WanAttention, x: torch.Tensor) -> torch.Tensor:
    return x.unflatten(2, (attn.heads, -1))


def self_attention(
    attn: WanAttention, x: torch.Tensor, rope: Rope, mask: torch.Tensor | None, prefix: KV | None = None
) -> tuple[torch.Tensor, KV]:
    """Masked self-attention of ``x (B, S, D)``, optionally over a cached key/value ``prefix`` first.

    mask: ``(S, S_prefix + S)`` bool, per sample ``(B, S, S_prefix + S)``, or None. Returns the output
    ``(B, S, D)`` and this call's own (rotated) keys and values, for a cache.
    """
    if getattr(attn, "fused_projections", False):
        raise RuntimeError("fused QKV projections are not supported; call unfuse_projections() first")
    q = _heads(attn, attn.norm_q(attn.to_q(x)))
    k = _heads(attn, attn.norm_k(attn.to_k(x)))
    v = _heads(attn, attn.to_v(x))
    q, k = apply_rope(q, rope), apply_rope(k, rope)
    own = (k, v)
    if prefix is not None:
        k = torch.cat([prefix[0].to(k.dtype), k], dim=1)
        v = torch.cat([prefix[1].to(v.dtype), v], dim=1)
    attn_mask = None
    if mask is not None:  # (S, S') shared or (B, S, S') per sample -> broadcast over heads
        attn_mask = mask.to(q.device)[:, None] if mask.dim() == 3 else mask.to(q.device)[None, None]
    out = F.scaled_dot_product_attention(
        q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), attn_mask=attn_mask
    )
    out = out.transpose(1, 2).flatten(2, 3).type_as(q)
    return attn.to_out[1](attn.to_out[0](out)), own


def text_keys_values(attn: WanAttention, text: torch.Tensor) -> KV:
    """Cross-attention keys/values of projected text ``(B, L, D)`` (cacheable per instruction)."""
    return _heads(attn, attn.norm_k(attn.to_k(text))), _heads(attn, attn.to_v(text))


def cross_attention(attn: WanAttention, x: torch.Tensor, text_kv: KV) -> torch.Tensor:
    """Unmasked attention of ``x (B, S, D)`` to the text keys/values."""
    q = _heads(attn, attn.norm_q(attn.to_q(x)))
    k, v = text_kv
    out = F.scaled_dot_product_attention(
        q.transpose(1, 2), k.to(q.dtype).transpose(1, 2), v.to(q.dtype).transpose(1, 2)
    )
    out = out.transpose(1, 2).flatten(2, 3).type_as(q)
    return attn.to_out[1](attn.to_out[0](out))


def block_forward(
    block: WanTransformerBlock,
    x: torch.Tensor,
    temb6: torch.Tensor,
    rope: Rope,
    mask: torch.Tensor | None,
    text_kv: KV,
    prefix: KV | None = None,
) -> tuple[torch.Tensor, KV]:
    """One Wan block (per-token modulation ``temb6 (B, S, 6, D)``) with a mask and an optional prefix."""
    mod = (block.scale_shift_table.unsqueeze(0) + temb6.float()).chunk(6, dim=2)
    shift, scale, gate, c_shift, c_scale, c_gate = (m.squeeze(2) for m in mod)
    h = (block.norm1(x.float()) * (1 + scale) + shift).type_as(x)
    attn_out, kv = self_attention(block.attn1, h, rope, mask, prefix)
    x = (x.float() + attn_out * gate).type_as(x)
    h = block.norm2(x.float()).type_as(x)
    x = x + cross_attention(block.attn2, h, text_kv)
    h = (block.norm3(x.float()) * (1 + c_scale) + c_shift).type_as(x)
    x = (x.float() + block.ffn(h).float() * c_gate).type_as(x)
    return x, kv


def all_text_keys_values(wan: WanTransformer3DModel, text_tokens: torch.Tensor) -> list[KV]:
    """Per-layer cross-attention keys/values of projected text ``(B, L, D)``."""
    return [text_keys_values(block.attn2, text_tokens) for block in wan.blocks]


def run_blocks(
    wan: WanTransformer3DModel,
    x: torch.Tensor,
    temb6: torch.Tensor,
    rope: Rope,
    mask: torch.Tensor | None,
    text_kv: list[KV],
    prefix: list[KV] | None = None,
    gradient_checkpointing: bool = False,
) -> tuple[torch.Tensor, list[KV]]:
    """All blocks over ``x (B, S, D)``; returns the hidden states and each layer's own keys/values."""
    kvs: list[KV] = []
    for i, block in enumerate(wan.blocks):
        pre = None if prefix is None else prefix[i]
        if gradient_checkpointing and torch.is_grad_enabled():
            x, kv = checkpoint(
                block_forward, block, x, temb6, rope, mask, text_kv[i], pre, use_reentrant=False
            )
        else:
            x, kv = block_forward(block, x, temb6, rope, mask, text_kv[i], pre)
        kvs.append(kv)
    return x, kvs


def output_features(wan: WanTransformer3DModel, x: torch.Tensor, temb: torch.Tensor) -> torch.Tensor:
    """Wan's output norm with per-token shift/scale from ``temb (B, S, D)``: ``(B, S, D)``."""
    shift, scale = (wan.scale_shift_table.unsqueeze(0) + temb.unsqueeze(2)).chunk(2, dim=2)
    return (wan.norm_out(x.float()) * (1 + scale.squeeze(2)) + shift.squeeze(2)).type_as(x)
