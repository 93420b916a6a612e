"""The validation objective: a model's own training loss on fixed held-out batches and fixed draws.

A flow-matching loss samples noise and a time per call; scored with fresh draws, two evaluations of
the same weights differ, and a search chases that noise. Here batch ``b`` is always scored with a
fresh ``torch.Generator`` seeded ``seed + b``, so every candidate, every search step and the final
merged model see the same noise and times: the objective is a deterministic function of the weights.

Generic over the model: the loss is ``loss_fn(model, batch, generator) -> scalar``, by default
:func:`compute_loss` (``model.compute_loss(batch, generator=generator)["loss"]``: ``WorldActionModel``,
the stage-advantage estimator, a test stand-in); :mod:`wam.merge.validation` supplies one for any trainer
task. The objective is the batch-size-weighted mean of the loss over the batches, i.e. the mean
per-sample loss when the model's loss is a per-sample mean.

A merged checkpoint carries the candidates' normalisation statistics mixed with the merge's own weights
(:meth:`~wam.merge.candidates.Candidates.mixed_norm_stats`), so one-hot weights give back a candidate exactly.
:class:`StatsMatchedObjective` scores every weight vector the same way: on batches normalised with the
statistics that weight vector's checkpoint will carry, built once per distinct statistics (candidates with
identical statistics: one set of batches for every weight vector).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import torch
from torch import nn

from wam.merge.candidates import MergeInputError


class NonFiniteLossError(MergeInputError):
    """The validation loss came out NaN or inf (bad validation data, or a model that overflows)."""


def batch_size(batch: Mapping) -> int:
    """Leading dimension of the first tensor (or list) in ``batch``."""
    for v in batch.values():
        if isinstance(v, torch.Tensor) and v.ndim > 0:
            return int(v.shape[0])
        if isinstance(v, (list, tuple)):
            return len(v)
    raise ValueError(f"cannot tell the batch size of a batch with keys {sorted(batch)}")


def to_device(obj: object, device: torch.device | str) -> object:
    """Move every tensor inside nested dicts/lists/tuples to ``device``."""
    if isinstance(obj, torch.Tensor):
        return obj.to(device)
    if isinstance(obj, Mapping):
        return {k: to_device(v, device) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_device(v, device) for v in obj]
    if isinstance(obj, tuple):
        return tuple(to_device(v, device) for v in obj)
    return obj


LossFn = Callable[[nn.Module, Mapping, torch.Generator], torch.Tensor]


def compute_loss(model: nn.Module, batch: Mapping, generator: torch.Generator) -> torch.Tensor:
    """The default loss: ``model.compute_loss(batch, generator=generator)["loss"]``."""
    return model.compute_loss(batch, generator=generator)["loss"]


class _LossCall(nn.Module):
    """``forward(batch, generator) -> loss``: lets ``functional_call`` reach the loss function."""

    def __init__(self, model: nn.Module, loss_fn: LossFn):
        super().__init__()
        self.model = model
        self.loss_fn = loss_fn

    def forward(self, batch: Mapping, generator: torch.Generator) -> torch.Tensor:
        return self.loss_fn(self.model, batch, generator)


class ValidationObjective:
    """Deterministic held-out loss over a fixed list of batches.

    batches: the held-out batches (model-specific dicts, e.g. the WAM batch of
    :mod:`wam.policies.world_action_model.batch`);
        moved to ``device`` once, here.
    seed: batch ``b`` is scored with ``torch.Generator(device).manual_seed(seed + b)``.
    loss_fn: ``(model, batch, generator) -> scalar loss``; default :func:`compute_loss`.
    """

    def __init__(self, batches: Sequence[Mapping], seed: int = 0, device: str | torch.device = "cpu",
                 loss_fn: LossFn = compute_loss):
        batches = list(batches)
        if not batches:
            raise ValueError("the validation set is empty: no batches to score the merge on")
        self.device = torch.device(device)
        self.batches = [to_device(b, self.device) for b in batches]
        sizes = [batch_size(b) for b in self.batches]
        if min(sizes) <= 0:
            raise ValueError("the validation set is empty: a batch has no samples")
        total = float(sum(sizes))
        self.shares = [s / total for s in sizes]
        self.seed = int(seed)
        self.n_samples = int(total)
        self.loss_fn = loss_fn

    def for_weights(self, weights: Sequence[float]) -> ValidationObjective:
        """The objective a weight vector is scored with: this one (its batches do not depend on them)."""
        return self

    def generator(self, b: int) -> torch.Generator:
        """The fresh generator batch ``b`` is always scored with."""
        return torch.Generator(device=self.device).manual_seed(self.seed + b)

    @torch.no_grad()
    def __call__(self, model: nn.Module) -> float:
        """Loss of ``model`` (put in eval mode) on the fixed batches and draws."""
        model.eval()
        total = 0.0
        for b, (batch, share) in enumerate(zip(self.batches, self.shares, strict=True)):
            total += share * float(self.loss_fn(model, batch, self.generator(b)))
        return _finite(total)

    def value_and_grad(
        self, model: nn.Module, params: Mapping[str, torch.Tensor],
        on_batch: Callable[[int], None] | None = None,
    ) -> tuple[float, dict[str, torch.Tensor]]:
        """Loss with ``params`` substituted into ``model`` and its gradient w.r.t. each of them.

        ``params``: name (as in ``model.state_dict()``) -> tensor of the stored shape; they are
        detached here, and gradients are accumulated batch by batch, so memory holds one batch's graph.
        Returns ``(loss, {name: dloss/dparam})``.
        """
        model.eval()
        call = _LossCall(model, self.loss_fn)
        leaves = {f"model.{k}": v.detach().requires_grad_(True) for k, v in params.items()}
        total = 0.0
        for b, (batch, share) in enumerate(zip(self.batches, self.shares, strict=True)):
            loss = torch.func.functional_call(call, leaves, (batch, self.generator(b)), strict=False)
            (share * loss).backward()
            total += share * float(loss.detach())
            if on_batch is not None:
                on_batch(b)
        grads = {}
        for k, v in leaves.items():
            grads[k.removeprefix("model.")] = v.grad if v.grad is not None else torch.zeros_like(v)
        return _finite(total), grads


class StatsMatchedObjective:
    """One :class:`ValidationObjective` per normalisation: ``stats_of(weights)`` (the statistics the merged
    checkpoint of those weights carries) -> ``build(stats)`` (its objective), built on first use, cached by
    the statistics' content."""

    def __init__(self, stats_of: Callable[[Sequence[float]], Mapping | None],
                 build: Callable[[Mapping | None], ValidationObjective]):
        self.stats_of, self.build = stats_of, build
        self._built: dict[str, ValidationObjective] = {}

    @staticmethod
    def key(stats: Mapping | None) -> str:
        """Content key of a statistics mapping (feature -> :class:`~data.normalize.FeatureStats`)."""
        import hashlib
        import json

        doc = None if stats is None else {k: v.to_json() for k, v in sorted(stats.items())}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def for_weights(self, weights: Sequence[float]) -> ValidationObjective:
        stats = self.stats_of(weights)
        key = self.key(stats)
        if key not in self._built:
            self._built[key] = self.build(stats)
        return self._built[key]

    @property
    def normalisations(self) -> int:
        """How many distinct statistics (so batch sets) were built."""
        return len(self._built)


def _finite(x: float) -> float:
    if not math.isfinite(x):
        raise NonFiniteLossError(f"validation loss is not finite ({x})")
    return x
