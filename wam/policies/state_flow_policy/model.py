"""``StateFlowModel``: an observation encoder and a flow-matching action expert, both small transformers.

Encoder tokens (``dim`` wide, a type embedding each): one instruction token (word embeddings plus word
positions, mean-pooled over the words), one robot token, one token per scene object (its name embedding plus
a projection of its 15 features, :mod:`wam.policies.privileged_state`); absent objects are masked as keys.
Action expert tokens: the noisy chunk ``x_tau (H, 7)`` cut into ``H / action_patch`` tokens; each expert block
is self-attention over the action tokens, cross-attention to the encoder tokens and an MLP, each modulated by
the flow time through adaLN-Zero ([DiT]: shift, scale and a zero-initialised gate). The velocity head is
zero-initialised, so training starts from ``v = 0``.

Flow matching in the project's convention (:mod:`wam.core.flow_matching`): ``x_tau = (1 - tau) x0 + tau x1``,
target ``x1 - x0``, tau = 0 noise, 1 data; the loss is the MSE over the real (unpadded) chunk steps. With
``rtc_max_delay`` D > 0 it trains for real-time chunking ([LIBERO-LQ]'s training-time RTC,
:mod:`wam.core.training_time_rtc`): a random committed prefix per sample enters clean, with per-token times.
With ``vlash_max_offset`` D > 0 it trains VLASH's future-state-aware prediction ([LIBERO-LQ] Table 1): the
targets start ``Δ ~ {0 .. D}`` steps ahead and the robot token holds the recorded state there, packed over
the shared observation (:meth:`StateFlowModel.encode_offsets`).

Batch (all tensors, ``B`` samples; ``K`` object slots; ``L`` words):
    ``words (B, L) int64``, ``word_mask (B, L) bool``, ``robot (B, 11) float32``, ``objects (B, K, 15)``,
    ``object_ids (B, K) int64``, ``object_mask (B, K) bool`` (True = present), ``actions (B, H, 7)``
    normalised, ``action_mask (B, H) bool`` (True = a real step, False = past the episode end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from wam.core.flow_matching import interpolate, sample_noise, sample_time, velocity_target
from wam.core.pretrained import PretrainedModel
from wam.core.training_time_rtc import (
    inpaint,
    prefix_mask,
    sample_delays,
    schedule_times,
    start_times,
)
from wam.policies.privileged_state import add_observation_embeddings, attend, mlp, observation_tokens
from wam.policies.state_flow_policy.config import MODEL_TYPE, StateFlowConfig


@dataclass
class Context:
    """Encoded observation: ``tokens (B, S, dim)`` and ``mask (B, S) bool`` (True = a real token);
    ``cross_kv``: each expert block's cross-attention keys and values of the tokens, filled by the first
    velocity call without gradients and reused by the next ones (the context is the same at every step)."""

    tokens: torch.Tensor
    mask: torch.Tensor
    cross_kv: list[tuple[torch.Tensor, torch.Tensor]] | None = field(default=None, repr=False, compare=False)

    def pooled(self) -> torch.Tensor:
        """The mean of the real tokens, ``(B, dim)`` (what a continuation router reads as ``z_k``)."""
        w = self.mask.to(self.tokens.dtype)[..., None]
        return (self.tokens * w).sum(1) / w.sum(1).clamp_min(1.0)

    def repeat(self, n: int) -> Context:
        """Each sample repeated ``n`` times in a row (several flow draws per observation)."""
        if n == 1:
            return self
        return Context(self.tokens.repeat_interleave(n, 0), self.mask.repeat_interleave(n, 0))


class SelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """``key_mask (B, S)`` (True = a real key), or a full ``(B, S, S)`` query-by-key mask."""
        q, k, v = self.qkv(x).chunk(3, dim=-1)
        mask = key_mask if key_mask is None or key_mask.ndim == 3 else key_mask[:, None, :]
        return self.out(attend(q, k, v, self.heads, mask))


class CrossAttention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(
        self, x: torch.Tensor, ctx: torch.Tensor, ctx_mask: torch.Tensor,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``kv``: the keys and values of ``ctx`` computed before (:attr:`Context.cross_kv`)."""
        k, v = self.kv(ctx).chunk(2, dim=-1) if kv is None else kv
        return self.out(attend(self.q(x), k, v, self.heads, ctx_mask[:, None, :]))


class EncoderBlock(nn.Module):
    """Pre-norm self-attention + MLP over the observation tokens."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, dropout: float):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, heads)
        self.mlp = mlp(dim, mlp_ratio * dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = x + self.drop(self.attn(self.norm1(x), mask))
        return x + self.drop(self.mlp(self.norm2(x)))


class ExpertBlock(nn.Module):
    """adaLN-Zero block: self-attention over action tokens, cross-attention to the context, MLP."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.norms = nn.ModuleList(nn.LayerNorm(dim, elementwise_affine=False) for _ in range(3))
        self.self_attn = SelfAttention(dim, heads)
        self.cross_attn = CrossAttention(dim, heads)
        self.mlp = mlp(dim, mlp_ratio * dim)
        self.modulation = nn.Linear(dim, 9 * dim)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def modulations(self, c: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The nine adaLN terms (shift, scale, gate per layer) of a time condition ``c``."""
        return self.modulation(F.silu(c if c.ndim == 3 else c[:, None])).chunk(9, dim=-1)

    def forward(
        self, x: torch.Tensor, c: torch.Tensor, ctx: Context, mods: tuple[torch.Tensor, ...] | None = None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``x (B, N, dim)``; ``c (B, dim)`` one time condition per sample, or ``(B, N, dim)`` per token;
        ``mods`` / ``kv``: its :meth:`modulations` and the context's cross-attention keys, if at hand."""
        mods = self.modulations(c) if mods is None else mods
        for i, layer in enumerate((self.self_attn, self.cross_attn, self.mlp)):
            shift, scale, gate = mods[3 * i : 3 * i + 3]
            h = self.norms[i](x) * (1 + scale) + shift
            if i == 0:
                h = layer(h)
            elif i == 1:
                h = layer(h, ctx.tokens, ctx.mask, kv)
            else:
                h = layer(h)
            x = x + gate * h
        return x


def time_features(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal features ``(B, dim)`` of flow times ``tau (B,)`` in [0, 1]."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, device=tau.device, dtype=torch.float32) / half)
    angles = 1000.0 * tau.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class StateFlowModel(PretrainedModel, nn.Module):
    """See the module docstring. ``config.objects`` / ``words`` must be filled (the data's vocabulary)."""

    model_type = MODEL_TYPE
    config_class = StateFlowConfig
    #: sampling (no gradients, eval mode) reuses the context's cross-attention keys and each flow time's adaLN
    #: terms across the steps (:meth:`velocity`); False recomputes them every step (benchmarks compare)
    reuse_sampling_terms: bool = True
    config_version = 6  # 2: goal_progress; 3: training-time RTC; 4: VLASH; 5: Legato-style ramp; 6: advantage
    legacy_defaults = {
        "advantage_condition": False,
        "advantage_dropout": 0.1,
        "advantage_deploy": "positive",
        "advantage_weight_negative": 1.0,
        "goal_progress": False,
        "rtc_max_delay": 0,
        "rtc_delay_decay": 0.0,
        "rtc_max_ramp": 0,
        "vlash_max_offset": 0,
        "vlash_offsets": 2,
    }

    def __init__(self, config: StateFlowConfig):
        super().__init__()
        if not config.objects or not config.words:
            raise ValueError(
                "StateFlowConfig has no vocabulary: build it with with_vocabulary(...) from data"
            )
        self.config = c = config
        d = c.dim
        advantage = (c.advantage_dropout, c.advantage_deploy) if c.advantage_condition else None
        add_observation_embeddings(
            self, len(c.words), len(c.objects), c.max_words, d, c.goal_progress, advantage
        )
        self.encoder = nn.ModuleList(
            EncoderBlock(d, c.heads, c.mlp_ratio, c.dropout) for _ in range(c.encoder_layers)
        )
        self.encoder_norm = nn.LayerNorm(d)
        width = c.action_patch * c.action_dim
        self.action_in = nn.Linear(width, d)
        self.action_pos = nn.Parameter(torch.zeros(c.n_action_tokens, d))
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.expert = nn.ModuleList(ExpertBlock(d, c.heads, c.mlp_ratio) for _ in range(c.expert_layers))
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False)
        self.final_modulation = nn.Linear(d, 2 * d)
        self.head = nn.Linear(d, width)
        for p in (self.word_pos, self.type_embed, self.action_pos):
            nn.init.normal_(p, std=0.02)
        for layer in (self.final_modulation, self.head):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    # ------------------------------------------------------------------ encoder
    def encode(self, batch: dict[str, torch.Tensor]) -> Context:
        """Observation tokens ``(B, 2 + K, dim)`` (``3 + K`` with ``goal_progress``: ``batch["goal"]`` and
        ``batch["goal_mask"]``, ``(B, MAX_CONJUNCTS)``) and their mask (module docstring for the batch).
        A VLASH model (``vlash_max_offset > 0``) encodes through :meth:`encode_offsets`."""
        if self.config.vlash_max_offset:
            return self.encode_offsets(batch)
        tokens, mask = observation_tokens(self, batch)
        for block in self.encoder:
            tokens = block(tokens, mask)
        return Context(self.encoder_norm(tokens), mask)

    def encode_offsets(self, batch: dict[str, torch.Tensor]) -> Context:
        """VLASH's packed encoding: one observation, ``R`` robot states (``batch["robot_ahead"] (B, R, 11)``,
        default ``batch["robot"]`` alone) -> ``R`` contexts, ``(B * R, S, dim)`` in sample-major order.

        The shared tokens (instruction, goal, objects) attend to the shared tokens only; robot token ``r``
        to the shared tokens and itself (a block-sparse mask), so context ``r`` equals a forward with robot
        state ``r`` alone, and the shared tokens are computed once for all ``R``."""
        robots = batch.get("robot_ahead")
        robots = batch["robot"][:, None] if robots is None else robots
        tokens, mask = observation_tokens(self, batch)
        shared = torch.cat([tokens[:, :1], tokens[:, 2:]], dim=1)  # without the robot token (index 1)
        shared_mask = torch.cat([mask[:, :1], mask[:, 2:]], dim=1)
        b, s, r = shared.shape[0], shared.shape[1], robots.shape[1]
        robot = self.robot_proj(robots) + self.type_embed[1]  # (B, R, dim)
        x = torch.cat([shared, robot], dim=1)
        allowed = torch.zeros(s + r, s + r, dtype=torch.bool, device=x.device)
        allowed[:, :s] = True
        allowed[s:, s:] = torch.eye(r, dtype=torch.bool, device=x.device)
        keys = torch.cat([shared_mask, torch.ones(b, r, dtype=torch.bool, device=x.device)], dim=1)
        full = allowed[None] & keys[:, None, :]
        for block in self.encoder:
            x = block(x, full)
        x = self.encoder_norm(x)
        per_offset = torch.cat(
            [x[:, None, :s].expand(b, r, s, x.shape[-1]), x[:, s:, None]], dim=2
        ).reshape(b * r, s + 1, x.shape[-1])
        own = torch.ones(b, r, 1, dtype=torch.bool, device=x.device)
        offset_mask = torch.cat([shared_mask[:, None].expand(b, r, s), own], dim=2).reshape(b * r, s + 1)
        return Context(per_offset, offset_mask)

    # ------------------------------------------------------------------ action expert
    def velocity(self, x: torch.Tensor, tau: torch.Tensor, ctx: Context) -> torch.Tensor:
        """``v(x_tau, tau | obs)``: ``x (B, H, 7)``; ``tau`` a scalar, ``(B,)``, or ``(B, N)`` one time per
        action token (training-time RTC's clean prefix tokens); ``ctx`` from :meth:`encode`."""
        c = self.config
        b, n = x.shape[0], c.n_action_tokens
        tau = torch.as_tensor(tau, dtype=torch.float32, device=x.device)
        h = self.action_in(x.reshape(b, n, c.action_patch * c.action_dim)) + self.action_pos
        reuse = self.reuse_sampling_terms and not torch.is_grad_enabled() and not self.training
        if reuse and ctx.cross_kv is None:
            ctx.cross_kv = [block.cross_attn.kv(ctx.tokens).chunk(2, dim=-1) for block in self.expert]
        kvs = ctx.cross_kv if reuse else [None] * len(self.expert)
        if tau.ndim == 2:  # per token: the adaLN modulation differs per token
            cond = self.time_mlp(time_features(tau.reshape(-1), c.dim)).reshape(b, n, c.dim)
            mods, final = [block.modulations(cond) for block in self.expert], self._final_terms(cond)
        elif reuse and (tau.ndim == 0 or bool((tau == tau.reshape(-1)[0]).all())):
            mods, final = self._time_terms(float(tau.reshape(-1)[0]))  # one time for all: cached per time
        else:
            cond = self.time_mlp(time_features(tau.reshape(-1).expand(b), c.dim))
            mods, final = [block.modulations(cond) for block in self.expert], self._final_terms(cond)
        for block, m, kv in zip(self.expert, mods, kvs, strict=True):
            h = block(h, None, ctx, m, kv)
        shift, scale = final
        h = self.final_norm(h) * (1 + scale) + shift
        return self.head(h).reshape(b, c.horizon, c.action_dim)

    def _final_terms(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The output layer's adaLN shift and scale of a time condition ``(B, dim)`` or ``(B, N, dim)``."""
        per_token = cond if cond.ndim == 3 else cond[:, None]
        return self.final_modulation(F.silu(per_token)).chunk(2, dim=-1)

    def _time_terms(self, tau: float) -> tuple[list[tuple[torch.Tensor, ...]], tuple[torch.Tensor, ...]]:
        """Every block's adaLN terms and the output layer's for flow time ``tau``, ``(1, 1, dim)`` each,
        cached per time for the parameters as they are (their identity and in-place version: a training step
        or a load invalidates the entry). The sampler's time grid is the same at every query, so these are
        computed once per time, not once per step of every query."""
        params = (*self.time_mlp.parameters(), *self.final_modulation.parameters(),
                  *(p for block in self.expert for p in block.modulation.parameters()))
        key = (tau, tuple((id(p), p._version) for p in params))
        cache = self.__dict__.setdefault("_time_cache", {})
        if key not in cache:
            if len(cache) > 256:
                cache.clear()
            t = torch.tensor([tau], device=self.action_pos.device)
            cond = self.time_mlp(time_features(t, self.config.dim))
            cache[key] = ([block.modulations(cond) for block in self.expert], self._final_terms(cond))
        return cache[key]

    def offset_samples(
        self, batch: dict[str, torch.Tensor], offsets: torch.Tensor | None = None
    ) -> tuple[Context, torch.Tensor, torch.Tensor]:
        """VLASH training: ``vlash_offsets`` offsets ``Δ ~ U{0 .. D}`` per sample (or ``offsets (B, m)``),
        packed over the shared observation; the targets ``actions[:, Δ : Δ + H]`` of the ``(B, D + H, 7)``
        window and their mask. Returns the ``(B * m)`` contexts, targets ``(B * m, H, 7)`` and step mask
        ``(B * m, H)``."""
        c = self.config
        b, m, h = batch["actions"].shape[0], c.vlash_offsets, c.horizon
        if "robot_ahead" not in batch or batch["actions"].shape[1] < c.vlash_max_offset + h:
            raise ValueError(
                f"a VLASH batch needs robot_ahead (B, D + 1, 11) and actions (B, D + H, 7) with D="
                f"{c.vlash_max_offset}, H={h} (the task's samples give them)"
            )
        device = batch["actions"].device
        if offsets is None:
            offsets = torch.randint(0, c.vlash_max_offset + 1, (b, m), device=device)
        m = offsets.shape[1]
        ahead = batch["robot_ahead"]
        robots = ahead.gather(1, offsets[..., None].expand(b, m, ahead.shape[-1]))
        ctx = self.encode_offsets({**batch, "robot_ahead": robots})
        steps = (offsets[..., None] + torch.arange(h, device=device)).reshape(b, m * h)  # (B, m H)
        x1 = batch["actions"].float().gather(1, steps[..., None].expand(b, m * h, c.action_dim))
        step_mask = batch["action_mask"].bool().gather(1, steps)
        return ctx, x1.reshape(b * m, h, c.action_dim), step_mask.reshape(b * m, h)

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``{"loss"}``: the flow-matching MSE over real chunk steps (``flow_samples`` draws per sample);
        with ``rtc_max_delay`` D > 0, each draw's first ``d ~ {0 .. D}`` steps are a clean prefix (clean
        values, tau = 1 on the tokens they fill) left out of the loss (:mod:`wam.core.training_time_rtc`)."""
        c = self.config
        n = c.flow_samples
        if c.vlash_max_offset:
            ctx, x1, step_mask = self.offset_samples(batch)
            ctx, x1, step_mask = ctx.repeat(n), x1.repeat_interleave(n, 0), step_mask.repeat_interleave(n, 0)
        else:
            ctx = self.encode(batch).repeat(n)
            x1 = batch["actions"].float().repeat_interleave(n, 0)
            step_mask = batch["action_mask"].bool().repeat_interleave(n, 0)
        x0 = sample_noise(tuple(x1.shape), device=x1.device)
        tau = sample_time((x1.shape[0],), c.time_sampling, device=x1.device)
        if c.rtc_max_delay:  # per-token times from the schedule; no ramp (r = 0): training-time RTC's
            b = x1.shape[0]
            delays = sample_delays(b, c.rtc_max_delay, c.rtc_delay_decay).to(x1.device)
            ramps = torch.zeros(b, dtype=torch.int64, device=x1.device)
            if c.rtc_max_ramp:  # Legato-style: each token on its own clock from its start time
                ramps = torch.randint(0, c.rtc_max_ramp + 1, (b,), device=x1.device)
            tau = schedule_times(start_times(delays, ramps, c.horizon, c.action_patch), tau)
            prefix = prefix_mask(delays, c.horizon)
            x_tau = inpaint(interpolate(x0, x1, tau.repeat_interleave(c.action_patch, dim=1)), x1, prefix)
            step_mask = step_mask & ~prefix
        else:
            x_tau = interpolate(x0, x1, tau)
        pred = self.velocity(x_tau, tau, ctx)
        err = (pred - velocity_target(x0, x1)).pow(2).mean(-1)
        m = step_mask.to(err.dtype)
        if c.advantage_weight_negative != 1.0:  # [Chi0]'s indicator as a loss weight, sample by sample
            from wam.policies.advantage_conditioning import advantage_weights

            b = len(batch["robot"])
            w = advantage_weights(batch, c.advantage_weight_negative, (b, 1)).to(m.device, m.dtype)
            m = m * w.repeat_interleave(len(m) // b, 0)
        return {"loss": (err * m).sum() / m.sum().clamp(min=1.0)}
