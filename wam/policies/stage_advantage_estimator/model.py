"""The stage-advantage estimator and the value-difference baseline: one encoder, two heads.

* ``objective="direct"`` (χ0's Stage Advantage, [Chi0] Eq. 3):
  ``A = f(s, s' | g) = tanh(head([z, z', z' - z, e(g)]))`` in [-1, 1], trained with MSE against
  ``clip(p(s') - p(s), -1, 1)``.
* ``objective="value"`` (the baseline [Chi0] argues against): ``V(s) = sigmoid(head([z, e(g)]))``
  in [0, 1] trained with MSE against ``p(s)`` on both frames of each pair, and ``A = V(s') - V(s)``. With
  ``use_stage`` each frame is conditioned on its own stage label; without it V is the global progress
  value of [Chi0]'s baseline.

``z = encoder(image, state)``: a small CNN over the views side by side ``(3, h, n_views * w)`` (uint8,
scaled to [-1, 1] here) and an MLP over the normalised 8-D state, fused to ``dim`` features; s and s'
share its weights. ``e(g)`` is a linear embedding of the scalar stage label (zero when ``use_stage``
is off). Checkpoints: :meth:`AdvantageEstimator.save_pretrained` / :meth:`~AdvantageEstimator.from_pretrained`
(``model.safetensors`` + ``model_config.json`` with ``"model_type": "stage_advantage_estimator"``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from wam.core.pretrained import PretrainedModel
from wam.policies.stage_advantage_estimator import POLICY_TYPE

MODEL_TYPE = POLICY_TYPE.name  # the one home of the name: the registration


@dataclass(frozen=True)
class EstimatorConfig:
    """Architecture of the estimator (saved as ``model_config.json``); ``image_size`` is per view."""

    objective: Literal["direct", "value"] = "direct"
    use_stage: bool = True
    image_size: tuple[int, int] = (32, 32)
    n_views: int = 2
    channels: tuple[int, ...] = (16, 32, 32)
    state_dim: int = 8
    dim: int = 128
    dropout: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        object.__setattr__(self, "channels", tuple(int(v) for v in self.channels))
        if self.objective not in ("direct", "value"):
            raise ValueError(f"objective={self.objective!r}: expected 'direct' or 'value'")
        if len(self.image_size) != 2 or min(self.image_size) < 1:
            raise ValueError(f"image_size={self.image_size}: expected (height, width) per view")
        if not self.channels or min(self.channels) < 1:
            raise ValueError(f"channels={self.channels}: expected one or more positive widths")
        down = 2 ** len(self.channels)
        h, w = self.image_size
        if h % down or (w * self.n_views) % down:
            raise ValueError(
                f"image_size={self.image_size} x {self.n_views} views: each side must be a multiple of "
                f"2^{len(self.channels)} = {down} (one stride-2 convolution per channel entry)"
            )
        if min(self.n_views, self.state_dim, self.dim) < 1 or not 0 <= self.dropout < 1:
            raise ValueError("n_views, state_dim and dim must be >= 1 and dropout in [0, 1)")


class FrameEncoder(nn.Module):
    """``image (B, 3, h, n_views * w) uint8`` + ``state (B, state_dim)`` -> ``(B, dim)`` features."""

    def __init__(self, cfg: EstimatorConfig):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(cfg.channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c, k, stride=2, padding=k // 2), nn.GroupNorm(1, c), nn.SiLU()]
            c_in = c
        self.conv = nn.Sequential(*layers)
        down = 2 ** len(cfg.channels)
        h, w = cfg.image_size[0] // down, cfg.image_size[1] * cfg.n_views // down
        self.image_proj = nn.Linear(c_in * h * w, cfg.dim)  # keeps where things are: no global pooling
        self.state_proj = nn.Sequential(
            nn.Linear(cfg.state_dim, cfg.dim), nn.SiLU(), nn.Linear(cfg.dim, cfg.dim)
        )
        self.fuse = nn.Sequential(
            nn.SiLU(), nn.Dropout(cfg.dropout), nn.Linear(2 * cfg.dim, cfg.dim), nn.SiLU()
        )

    def forward(self, image: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        x = image.to(self.image_proj.weight.dtype) / 127.5 - 1.0
        x = self.image_proj(self.conv(x).flatten(1))
        return self.fuse(torch.cat([x, self.state_proj(state.to(x.dtype))], dim=-1))


class AdvantageEstimator(PretrainedModel, nn.Module):
    """Direct estimator or value baseline over a shared :class:`FrameEncoder` (module docstring)."""

    model_type = MODEL_TYPE
    config_class = EstimatorConfig

    def __init__(self, config: EstimatorConfig):
        super().__init__()
        self.config = config
        d = config.dim
        self.encoder = FrameEncoder(config)
        self.stage_embed = nn.Linear(1, d) if config.use_stage else None  # no unused weights under DDP
        width = 4 * d if config.objective == "direct" else 2 * d
        self.head = nn.Sequential(nn.Linear(width, d), nn.SiLU(), nn.Linear(d, 1))

    def _stage(self, g: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """``(B,)`` stage labels -> ``(B, dim)`` (zeros without stage conditioning)."""
        if self.stage_embed is None:
            return torch.zeros_like(like)
        return self.stage_embed(g.to(like.dtype).reshape(-1, 1))

    def value(self, image: torch.Tensor, state: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """``V(s | g)`` ``(B,)`` in [0, 1] (value objective only)."""
        if self.config.objective != "value":
            raise RuntimeError(
                "value() needs objective='value'; the direct estimator predicts differences only"
            )
        z = self.encoder(image, state)
        return torch.sigmoid(self.head(torch.cat([z, self._stage(stage, z)], dim=-1))[:, 0])

    def forward(
        self,
        image_a: torch.Tensor,
        state_a: torch.Tensor,
        image_b: torch.Tensor,
        state_b: torch.Tensor,
        stage_a: torch.Tensor,
        stage_b: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Advantage of going from s (``_a``) to s' (``_b``): ``(B,)`` in [-1, 1].

        Images ``(B, 3, h, n_views * w) uint8``, states ``(B, state_dim)`` normalised, stage labels ``(B,)``
        (``stage_b`` is read by the value objective only; it defaults to ``stage_a``).
        """
        if self.config.objective == "value":
            stage_b = stage_a if stage_b is None else stage_b
            return self.value(image_b, state_b, stage_b) - self.value(image_a, state_a, stage_a)
        za, zb = self.encoder(image_a, state_a), self.encoder(image_b, state_b)
        x = torch.cat([za, zb, zb - za, self._stage(stage_a, za)], dim=-1)
        return torch.tanh(self.head(x)[:, 0])

    def predict(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """:meth:`forward` on a pair batch (:mod:`~.data`)."""
        return self(
            batch["image_a"],
            batch["state_a"],
            batch["image_b"],
            batch["state_b"],
            batch["stage_a"],
            batch.get("stage_b"),
        )

    def compute_loss(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``loss`` (minimised), ``loss_adv`` (advantage MSE to the target, either objective), ``mae``."""
        target = batch["target"].float()
        if self.config.objective == "direct":
            pred = self.predict(batch).float()
            loss = F.mse_loss(pred, target)
            adv_mse = loss.detach()
        else:
            va = self.value(batch["image_a"], batch["state_a"], batch["stage_a"]).float()
            vb = self.value(batch["image_b"], batch["state_b"], batch["stage_b"]).float()
            loss = 0.5 * (
                F.mse_loss(va, batch["progress_a"].float()) + F.mse_loss(vb, batch["progress_b"].float())
            )
            pred = (vb - va).detach()
            adv_mse = F.mse_loss(pred, target)
        return {"loss": loss, "loss_adv": adv_mse, "mae": (pred.detach() - target).abs().mean()}
