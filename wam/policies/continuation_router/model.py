"""The router: ``p_k = P(RELEASE | z_k, R_k)`` from the policy's pooled encoding and the previous tail.

Input (raw, as :class:`wam.core.execution.routing.Boundary` gives them): ``features (B, D_z)``, ``reference
(B, H, 7)`` raw actions zero-padded to H, ``mask (B, H)`` (1 where the tail has an action). The model
standardises both with the statistics of its training labels (stored in the config, so the checkpoint is
self-contained), zeroes the padded rows, and runs an MLP on ``[z, R (flattened), mask]`` to one logit.

The config also names what the router was trained for, checked before any episode: the base checkpoint's
fingerprint, the scheme's spec (RETAIN's setting) and the delay d.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from wam.core.pretrained import PretrainedModel
from wam.policies.continuation_router import POLICY_TYPE

MODEL_TYPE = POLICY_TYPE.name


@dataclass(frozen=True)
class RouterConfig:
    """A recipe's ``model`` section (``hidden``, ``layers``, ``dropout``, ``pos_weight``); the rest is filled
    from the label set when training starts (0 / empty in a recipe)."""

    hidden: int = 128
    layers: int = 2
    dropout: float = 0.1
    pos_weight: float = 1.0  # BCE weight of a RELEASE label (1: the labels as they come)
    feature_dim: int = 0
    horizon: int = 0
    action_dim: int = 7
    feature_mean: tuple[float, ...] = ()
    feature_std: tuple[float, ...] = ()
    action_mean: tuple[float, ...] = ()
    action_std: tuple[float, ...] = ()
    base_fingerprint: str = ""
    base_execution: str = ""
    base_delay: int = 0

    def __post_init__(self) -> None:
        if self.hidden < 1 or self.layers < 1 or not 0 <= self.dropout < 1 or self.pos_weight <= 0:
            raise ValueError("need hidden >= 1, layers >= 1, dropout in [0, 1) and pos_weight > 0")
        if self.feature_dim < 0 or self.horizon < 0 or self.base_delay < 0:
            raise ValueError("feature_dim, horizon and base_delay must be >= 0")
        if self.feature_mean and not (len(self.feature_mean) == len(self.feature_std) == self.feature_dim):
            raise ValueError(f"feature_mean / feature_std need feature_dim={self.feature_dim} entries")
        if self.action_mean and not (len(self.action_mean) == len(self.action_std) == self.action_dim):
            raise ValueError(f"action_mean / action_std need action_dim={self.action_dim} entries")

    @property
    def complete(self) -> bool:
        """Filled from a label set (what a model needs to be built)."""
        return bool(self.feature_dim and self.horizon and self.feature_mean and self.action_mean)


class ContinuationRouter(PretrainedModel, nn.Module):
    """See the module docstring."""

    model_type = MODEL_TYPE
    config_class = RouterConfig

    def __init__(self, config: RouterConfig):
        super().__init__()
        if not config.complete:
            raise ValueError(
                "ContinuationRouter: feature_dim, horizon and the normalisation come from the label set "
                "(RouterTask fills them); got an incomplete config"
            )
        self.config = config
        c = config
        for name in ("feature_mean", "feature_std", "action_mean", "action_std"):
            value = torch.tensor(getattr(c, name), dtype=torch.float32)
            self.register_buffer(name, value, persistent=False)  # from the config, not the weights
        width = c.feature_dim + c.horizon * (c.action_dim + 1)
        layers: list[nn.Module] = []
        for _ in range(c.layers):
            layers += [nn.Linear(width, c.hidden), nn.GELU(), nn.Dropout(c.dropout)]
            width = c.hidden
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The RELEASE logit ``(B,)`` (module docstring for the inputs)."""
        c = self.config
        if features.shape[-1] != c.feature_dim or reference.shape[-2:] != (c.horizon, c.action_dim):
            raise ValueError(
                f"ContinuationRouter: features {tuple(features.shape)} / reference {tuple(reference.shape)}, "
                f"trained for (B, {c.feature_dim}) / (B, {c.horizon}, {c.action_dim})"
            )
        z = (features.float() - self.feature_mean) / self.feature_std
        m = mask.float()
        r = (reference.float() - self.action_mean) / self.action_std * m[..., None]
        return self.net(torch.cat([z, r.flatten(1), m], dim=-1))[:, 0]

    @torch.inference_mode()
    def probability(self, features, reference, mask) -> float:
        """``p_k`` of one boundary (numpy or tensors, unbatched: ``(D_z,)``, ``(H, 7)``, ``(H,)``)."""
        f, r, m = (torch.as_tensor(x, dtype=torch.float32)[None] for x in (features, reference, mask))
        return float(torch.sigmoid(self(f, r, m))[0])

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """BCE on the labels (``pos_weight`` on RELEASE) and the accuracy at ``p > 0.5``."""
        logit = self(batch["features"], batch["reference"], batch["mask"])
        label = batch["label"].float()
        weight = torch.tensor(self.config.pos_weight, dtype=logit.dtype, device=logit.device)
        loss = nn.functional.binary_cross_entropy_with_logits(logit, label, pos_weight=weight)
        accuracy = ((logit > 0).float() == label).float().mean()
        return {"loss": loss, "accuracy": accuracy, "release_rate": (logit > 0).float().mean()}
