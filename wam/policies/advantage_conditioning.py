"""The stage-advantage indicator as an input of a policy (χ0 [Chi0]: train on both labels, deploy "positive").

:class:`AdvantageConditioner` is the world-action model's ``extra_conditioner`` when
``WAMConfig.advantage_condition`` is on: a learned embedding of the indicator, added to the state token of
its block. The indicator is estimated per action chunk, so a clip carries one label per block
(``batch["advantage"] (B, n_blocks)`` in {0, 1}, each block's at its first action step, valid where
``batch["advantage_mask"]``; a ``(B,)`` label conditions every block of its clip). Three rows: 0 = negative,
1 = positive, 2 = unknown. In training, each label is replaced by "unknown" with probability ``dropout``, so
one model learns the conditioned and the unconditioned branch (labels whose mask is False are "unknown"
too). The paper's other use, weighting the loss by the indicator, is ``WAMConfig.advantage_weight_negative``
(each negative block's action loss times that weight; 0: trained on positive blocks only). At inference (no
batch: the closed loop) the configured deployment value is used — "positive" by default, as χ0's code
[kai0] deploys.

For text-conditioned policies without such a hook, :func:`advantage_prompt` is [kai0]'s
alternative: ``"<task> Advantage: positive|negative"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

NEGATIVE, POSITIVE, UNKNOWN = 0, 1, 2
DEPLOY = {"negative": NEGATIVE, "positive": POSITIVE, "none": UNKNOWN}


def advantage_prompt(task: str, positive: bool | None) -> str:
    """``task`` with the χ0 prompt suffix of [kai0] (``None``: unchanged)."""
    if positive is None:
        return task
    return f"{task} Advantage: {'positive' if positive else 'negative'}"


class AdvantageConditioner(nn.Module):
    """``batch -> (B, dim)`` embedding of the advantage indicator (module docstring)."""

    def __init__(self, dim: int, dropout: float = 0.1, deploy: str = "positive"):
        super().__init__()
        if not 0 <= dropout <= 1:
            raise ValueError(f"advantage dropout must lie in [0, 1], got {dropout}")
        if deploy not in DEPLOY:
            raise ValueError(f"advantage deploy value {deploy!r}: expected one of {sorted(DEPLOY)}")
        self.table = nn.Embedding(3, dim)
        nn.init.normal_(self.table.weight, std=0.02)
        self.dropout, self.deploy = float(dropout), deploy

    def indices(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """int64 rows of the indicator's shape (``(B,)`` per clip or ``(B, n_blocks)`` per block): the
        indicator, "unknown" where masked out or dropped (training only, each label on its own)."""
        if "advantage" not in batch:
            raise KeyError(
                "advantage_condition is on but the batch has no 'advantage' indicator: train on a labelled "
                "dataset (wam-advantage label) with data.advantage_key=advantage"
            )
        adv = torch.as_tensor(batch["advantage"], device=self.table.weight.device)
        idx = (adv > 0.5).long()
        mask = batch.get("advantage_mask")
        if mask is not None:
            idx = torch.where(torch.as_tensor(mask, device=idx.device).reshape(idx.shape), idx, UNKNOWN)
        if self.training and self.dropout > 0:
            drop = torch.rand(idx.shape, device="cpu").to(idx.device) < self.dropout
            idx = torch.where(drop, UNKNOWN, idx)
        return idx

    def forward(self, batch: Mapping[str, Any]) -> torch.Tensor:
        return self.table(self.indices(batch))

    def inference(self, batch_size: int) -> torch.Tensor:
        """``(batch_size, dim)``: the deployment value's embedding (closed-loop sampling)."""
        dev = self.table.weight.device
        idx = torch.full((batch_size,), DEPLOY[self.deploy], dtype=torch.long, device=dev)
        return self.table(idx)


def advantage_weights(batch: Mapping[str, Any], negative: float, shape: tuple[int, int]) -> torch.Tensor:
    """``(B, n_blocks)`` float loss weights: ``negative`` on blocks labelled negative, 1 on positive and
    unknown (masked) ones; a ``(B,)`` label weights every block of its clip."""
    if "advantage" not in batch:
        raise KeyError(
            "advantage_weight_negative is set but the batch has no 'advantage' indicator: train on a "
            "labelled dataset (wam-advantage label) with data.advantage_key=advantage"
        )
    adv = torch.as_tensor(batch["advantage"]).float()
    valid = torch.as_tensor(batch.get("advantage_mask", torch.ones_like(adv, dtype=torch.bool))).bool()
    if adv.dim() == 1:
        adv, valid = adv[:, None].expand(shape), valid[:, None].expand(shape)
    if tuple(adv.shape) != tuple(shape):
        raise ValueError(f"batch['advantage'] has shape {tuple(adv.shape)}; expected {shape} (B, n_blocks)")
    return torch.where(valid & (adv <= 0.5), torch.tensor(float(negative)), torch.tensor(1.0))
