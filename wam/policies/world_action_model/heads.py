"""The new (non-Wan) modules: state encoder, action encoder (action + time) and action decoder.

They map between robot quantities and the backbone's width D; all are trainable and initialised
fresh when the backbone comes from a pretrained Wan folder.
"""

from __future__ import annotations

import torch
from diffusers.models.embeddings import get_timestep_embedding
from torch import nn


class StateEncoder(nn.Module):
    """``(B, n, state_dim)`` normalised states (+ optional condition, ``(B, D)`` for every block or
    ``(B, n, D)`` one per block) -> ``(B, n, D)``."""

    def __init__(self, state_dim: int, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(state_dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, state: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        x = self.net(state)
        if condition is None:
            return x
        return x + (condition[:, None, :] if condition.dim() == 2 else condition).to(x.dtype)


class ActionEncoder(nn.Module):
    """Noisy actions ``(B, n, H, action_dim)`` and their times ``tau (B, n)`` (or ``(B, n, H)``, one per
    step: training-time RTC's clean prefix) -> ``(B, n * H, D)``.

    Each step's action and a sinusoidal code of its tau go through an MLP; a learned embedding
    of the step index (0..H-1) orders the chunk (action tokens share a RoPE position within a block).
    """

    def __init__(self, action_dim: int, horizon: int, dim: int, time_dim: int = 256):
        super().__init__()
        self.time_dim = time_dim
        self.action_in = nn.Linear(action_dim, dim)
        self.time_in = nn.Linear(time_dim, dim)
        self.mix = nn.Sequential(nn.SiLU(), nn.Linear(2 * dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        self.step = nn.Parameter(torch.randn(horizon, dim) * 0.02)

    def forward(self, actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        b, n, h, _ = actions.shape
        code = get_timestep_embedding(
            tau.reshape(-1).float() * 1000.0, self.time_dim, flip_sin_to_cos=True, downscale_freq_shift=0
        )
        t = self.time_in(code.to(self.time_in.weight.dtype))
        t = t.view(b, n, h, -1) if tau.ndim == 3 else t.view(b, n, 1, -1).expand(b, n, h, -1)
        a = self.action_in(actions)
        x = self.mix(torch.cat([a, t.to(a.dtype)], dim=-1)) + self.step.to(a.dtype)
        return x.reshape(b, n * h, -1)


class ActionDecoder(nn.Module):
    """Output features ``(B, n * H, D)`` -> velocities ``(B, n, H, action_dim)``."""

    def __init__(self, dim: int, action_dim: int, horizon: int):
        super().__init__()
        self.horizon = horizon
        self.proj = nn.Linear(dim, action_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        return self.proj(x).view(b, -1, self.horizon, self.proj.out_features)
