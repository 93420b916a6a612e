"""``ActModel``: ACT's encoder-decoder on the privileged state, with ACTSmooth's packed multi-delay prefix.

Encoder sequence (``dim`` wide): the shared tokens ``[latent z, state tokens, past prefix (k)]`` (the state
tokens of :func:`wam.policies.privileged_state.observation_tokens`: instruction, robot, [goal], objects), then
one *branch* of ``D`` tokens per delay evaluated: branch ``d`` holds the future prefix ``a[t : t + d]`` and
``D - d`` learned pad tokens. A branch attends to the shared tokens and to itself; the shared tokens attend to
each other only (:func:`packed_masks`). So every branch sees exactly what a forward with that one delay sees,
and training evaluates all ``D`` delays in one sequence of ``S + D^2`` tokens ([ACTSmooth]'s packing; the
naive alternative repeats every sample ``D`` times). The decoder packs the branches the same way: ``C``
query tokens per branch, self-attention within the branch, cross-attention to the shared tokens and the
branch's own.

Actions are normalised (:mod:`data.normalize`); with ``relative_actions`` every action read or predicted is
``a - a_t`` (the anchor ``a_t``: the action of the observation's step, the first committed one), and the
anchor itself enters through the robot token (LIBERO's actions are velocity-like deltas: the robot state does
not carry the commanded action as a position-controlled arm's does).

Batch (``B`` samples): the state-token keys (:func:`~wam.policies.privileged_state.observation_tokens`),
``actions (B, W, 7)`` normalised, the window ``a[t - k : t - k + W]`` (``W = k + D + C`` in training, at least
``k + D`` at inference), ``action_mask (B, W) bool`` (True = a real step; padding otherwise).
"""

from __future__ import annotations

import torch
from torch import nn

from wam.core.pretrained import PretrainedModel
from wam.policies.act.config import MODEL_TYPE, ActConfig
from wam.policies.privileged_state import (
    ROBOT_FEATURES,
    add_observation_embeddings,
    attend,
    mlp,
    observation_tokens,
)


def packed_masks(
    shared_valid: torch.Tensor, n_branches: int, branch_len: int, chunk: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The block-sparse masks of a packed sequence (True = may attend).

    shared_valid: ``(B, S) bool``, the shared tokens that exist (absent objects are False). Returns
    ``encoder (B, N, N)``, ``decoder_self (n*C, n*C)`` and ``decoder_cross (B, n*C, N)`` with
    ``N = S + n * branch_len``: a shared query sees the shared keys; a branch query sees the shared keys and
    its own branch's.
    """
    b, s = shared_valid.shape
    device = shared_valid.device
    group = torch.cat(
        [
            torch.full((s,), -1, device=device),
            torch.arange(n_branches, device=device).repeat_interleave(branch_len),
        ]
    )  # (N,): -1 shared, else the branch
    key_valid = torch.cat([shared_valid, shared_valid.new_ones(b, n_branches * branch_len)], dim=1)
    key_shared = group[None, :] == -1
    same = group[:, None] == group[None, :]
    enc = (key_shared | (same & (group[:, None] >= 0)))[None] & key_valid[:, None, :]
    query_branch = torch.arange(n_branches, device=device).repeat_interleave(chunk)  # (n*C,)
    dec_self = query_branch[:, None] == query_branch[None, :]
    dec_cross = (key_shared | (group[None, :] == query_branch[:, None]))[None] & key_valid[:, None, :]
    return enc, dec_self, dec_cross


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q, self.kv, self.out = nn.Linear(dim, dim), nn.Linear(dim, 2 * dim), nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        k, v = self.kv(ctx).chunk(2, dim=-1)
        return self.out(attend(self.q(x), k, v, self.heads, mask))


class Block(nn.Module):
    """Pre-norm self-attention [+ cross-attention to a memory] + MLP, each under a mask."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, dropout: float, cross: bool = False):
        super().__init__()
        self.norm1, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.self_attn = Attention(dim, heads)
        self.cross_attn = Attention(dim, heads) if cross else None
        self.norm2 = nn.LayerNorm(dim) if cross else None
        self.mlp = mlp(dim, mlp_ratio * dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x, mask, memory=None, cross_mask=None) -> torch.Tensor:
        h = self.norm1(x)
        x = x + self.drop(self.self_attn(h, h, mask))
        if self.cross_attn is not None:
            x = x + self.drop(self.cross_attn(self.norm2(x), memory, cross_mask))
        return x + self.drop(self.mlp(self.norm3(x)))


class ActModel(PretrainedModel, nn.Module):
    """See the module docstring. ``config.objects`` / ``words`` must be filled (the data's vocabulary)."""

    model_type = MODEL_TYPE
    config_class = ActConfig
    config_version = 1

    def __init__(self, config: ActConfig):
        super().__init__()
        if not config.objects or not config.words:
            raise ValueError("ActConfig has no vocabulary: build it with with_vocabulary(...) from data")
        self.config = c = config
        d, a = c.dim, c.action_dim
        add_observation_embeddings(self, len(c.words), len(c.objects), c.max_words, d, c.goal_progress)
        self.latent_proj = nn.Linear(c.latent_dim, d)
        self.latent_embed = nn.Parameter(torch.zeros(d))
        self.prefix_proj = nn.Linear(a, d)
        self.prefix_pad = nn.Parameter(torch.zeros(d))
        self.past_pos = nn.Parameter(torch.zeros(c.past_prefix, d))
        self.future_pos = nn.Parameter(torch.zeros(c.max_delay, d))
        if c.relative_actions:
            self.anchor_proj = nn.Linear(a, d)
        self.encoder = nn.ModuleList(
            Block(d, c.heads, c.mlp_ratio, c.dropout) for _ in range(c.encoder_layers)
        )
        self.encoder_norm = nn.LayerNorm(d)
        self.query_pos = nn.Parameter(torch.zeros(c.chunk, d))
        self.decoder = nn.ModuleList(
            Block(d, c.heads, c.mlp_ratio, c.dropout, cross=True) for _ in range(c.decoder_layers)
        )
        self.decoder_norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, a)
        if c.use_vae:
            self.vae_cls = nn.Parameter(torch.zeros(d))
            self.vae_robot = nn.Linear(ROBOT_FEATURES, d)
            self.vae_action = nn.Linear(a, d)
            self.vae_pos = nn.Parameter(torch.zeros(c.chunk + 2, d))
            self.vae_encoder = nn.ModuleList(
                Block(d, c.heads, c.mlp_ratio, c.dropout) for _ in range(c.vae_layers)
            )
            self.vae_out = nn.Linear(d, 2 * c.latent_dim)
        for p in (
            self.word_pos,
            self.type_embed,
            self.latent_embed,
            self.prefix_pad,
            self.past_pos,
            self.future_pos,
            self.query_pos,
        ):
            nn.init.normal_(p, std=0.02)
        if c.use_vae:
            for p in (self.vae_cls, self.vae_pos):
                nn.init.normal_(p, std=0.02)

    # ------------------------------------------------------------------ pieces
    def relative(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(actions - anchor, anchor)`` with ``relative_actions`` (anchor ``actions[:, k]``, ``(B, 7)``),
        else ``(actions, None)``."""
        if not self.config.relative_actions:
            return actions, None
        anchor = actions[:, self.config.past_prefix]
        return actions - anchor[:, None], anchor

    def _prefix_tokens(self, values: torch.Tensor, real: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """``values (B, n, 7)`` -> ``(B, n, dim)``: projected where ``real (B, n)``, else the pad token."""
        tokens = torch.where(real[..., None], self.prefix_proj(values), self.prefix_pad)
        return tokens + pos

    def vae_latent(self, batch: dict[str, torch.Tensor], rel: torch.Tensor):
        """``(z, mu, logvar)``, each ``(B, latent_dim)``, from the robot and the chunk ``a[t : t + C]``."""
        c, k = self.config, self.config.past_prefix
        chunk, real = rel[:, k : k + c.chunk], batch["action_mask"][:, k : k + c.chunk].bool()
        b = chunk.shape[0]
        tokens = (
            torch.cat(
                [
                    self.vae_cls.expand(b, 1, -1),
                    self.vae_robot(batch["robot"])[:, None],
                    self.vae_action(chunk),
                ],
                1,
            )
            + self.vae_pos
        )
        valid = torch.cat([real.new_ones(b, 2), real], dim=1)
        mask = valid[:, None, :].expand(-1, valid.shape[1], -1)
        for block in self.vae_encoder:
            tokens = block(tokens, mask)
        mu, logvar = self.vae_out(tokens[:, 0]).chunk(2, dim=-1)
        return mu + (0.5 * logvar).exp() * torch.randn_like(mu), mu, logvar

    def predict(
        self, batch: dict[str, torch.Tensor], delays: torch.Tensor, latent: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Normalised chunks ``(B, n, C, 7)``, one per branch: ``delays (B, n) int64``, the future-prefix
        length of each branch (0 for vanilla ACT, else ``1..D``); ``latent (B, latent_dim)`` (default 0)."""
        c, k, big_d = self.config, self.config.past_prefix, self.config.max_delay
        actions, real = batch["actions"].float(), batch["action_mask"].bool()
        b, n = delays.shape
        if int(delays.max()) > big_d or int(delays.min()) < (1 if big_d else 0):
            raise ValueError(f"delays {delays.unique().tolist()} outside {{1..D}} (D={big_d}; 0 when D=0)")
        rel, anchor = self.relative(actions)
        extra = None if anchor is None else self.anchor_proj(anchor)
        state, state_valid = observation_tokens(self, batch, robot_extra=extra)
        z = latent if latent is not None else actions.new_zeros(b, c.latent_dim)
        shared = [self.latent_proj(z)[:, None] + self.latent_embed, state]
        if k:
            shared.append(self._prefix_tokens(rel[:, :k], real[:, :k], self.past_pos))
        shared = torch.cat(shared, dim=1)
        valid = torch.cat([state_valid.new_ones(b, 1), state_valid, state_valid.new_ones(b, k)], dim=1)
        tokens = [shared]
        if big_d:  # branch j: the future prefix a[t : t + d_j], padded to D
            future, future_real = rel[:, k : k + big_d], real[:, k : k + big_d]
            position = torch.arange(big_d, device=delays.device)
            used = (position[None, None] < delays[..., None]) & future_real[:, None]  # (B, n, D)
            branch = self._prefix_tokens(future[:, None].expand(-1, n, -1, -1), used, self.future_pos)
            tokens.append(branch.reshape(b, n * big_d, -1))
        x = torch.cat(tokens, dim=1)
        enc_mask, dec_self, dec_cross = packed_masks(valid, n, big_d, c.chunk)
        for block in self.encoder:
            x = block(x, enc_mask)
        memory = self.encoder_norm(x)
        h = self.query_pos.repeat(n, 1)[None].expand(b, -1, -1)
        for block in self.decoder:
            h = block(h, dec_self, memory, dec_cross)
        out = self.head(self.decoder_norm(h)).reshape(b, n, c.chunk, c.action_dim)
        return out if anchor is None else out + anchor[:, None, None]

    # ------------------------------------------------------------------ training
    def training_delays(self, batch_size: int, device: torch.device | None = None) -> torch.Tensor:
        """``(B, n)``: every delay ``1..D`` as one branch each (``[[0]]`` rows for vanilla ACT)."""
        d = self.config.max_delay
        row = torch.arange(1, d + 1, device=device) if d else torch.zeros(1, dtype=torch.long, device=device)
        return row[None].expand(batch_size, -1)

    def compute_loss(self, batch: dict[str, torch.Tensor], delays: torch.Tensor | None = None):
        """``{"loss", "l1"[, "kl"]}``: L1 over the real steps of every branch's chunk ``a[t + d : t + d + C]``
        (all delays at once by default, :meth:`training_delays`), plus ``kl_weight`` x KL with the CVAE."""
        c, k = self.config, self.config.past_prefix
        actions, real = batch["actions"].float(), batch["action_mask"].bool()
        b = actions.shape[0]
        delays = self.training_delays(b, actions.device) if delays is None else delays
        latent = kl = None
        if c.use_vae and self.training:
            latent, mu, logvar = self.vae_latent(batch, self.relative(actions)[0])
            kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
        pred = self.predict(batch, delays, latent)
        index = k + delays[..., None] + torch.arange(c.chunk, device=delays.device)  # (B, n, C)
        rows = torch.arange(b, device=delays.device)[:, None, None]
        target, target_real = actions[rows, index], real[rows, index]
        m = target_real[..., None].to(pred.dtype).expand_as(pred)
        l1 = ((pred - target).abs() * m).sum() / m.sum().clamp(min=1.0)
        out = {"l1": l1, "loss": l1}
        if kl is not None:
            out["kl"] = kl
            out["loss"] = l1 + c.kl_weight * kl
        return out
