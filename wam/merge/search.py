"""Searches for the mixing weights alpha (on the simplex) of [Chi0] Eq. 2, as [kai0] runs them.

Every method returns a :class:`SearchResult`: the weights, the validation loss of the merged model
(``None`` when nothing was scored), every candidate's own loss, and a trace of what was tried.

- ``average``: alpha_i = 1/n.
- ``inverse-loss``: alpha_i proportional to L_i^-2 (L_i: candidate i's validation loss).
- ``greedy``: start from the best single candidate; repeatedly add the candidate whose inclusion, with
  equal weights over the chosen set, lowers the loss most; stop when no addition lowers it.
- ``gradient``: alpha = softmax(z), z = 0 at the start (the average); exact gradient of the loss w.r.t.
  z through the mixed parameters; Adam with a cosine-decaying step; the best weights seen are kept.
  The tensors that differ between candidates are stacked once, ``(n, *shape)`` each: this method holds
  ``n`` copies of the varying part of the model (frozen parts shared by all candidates are not copied).

Scores come from :class:`MergeScorer`, which writes ``sum_i alpha_i theta_i`` (float64 sums, cast to
the stored dtype, streamed from the candidate files) into one resident model and evaluates the
deterministic :class:`~wam.merge.objective.ValidationObjective`, so all methods share one objective.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from wam.merge.candidates import GROUP_BYTES, Candidates, MergeInputError, check_weights
from wam.merge.objective import NonFiniteLossError, StatsMatchedObjective, ValidationObjective

METHODS = ("average", "inverse-loss", "greedy", "gradient")


@dataclass
class SearchResult:
    """weights: ``(n,)`` on the simplex; trace: JSON-ready records of the search."""

    method: str
    weights: list[float]
    merged_loss: float | None = None
    candidate_losses: list[float] | None = None
    trace: list[dict] = field(default_factory=list)


class MergeScorer:
    """Scores weight vectors on one resident model (loaded once from the first candidate).

    Memory: the model, plus one group of tensors per candidate read at a time; results are cached
    by weight vector, so re-scoring a vector costs nothing.
    """

    def __init__(self, candidates: Candidates, model: nn.Module,
                 objective: ValidationObjective | StatsMatchedObjective, group_bytes: int = GROUP_BYTES):
        self.candidates, self.model, self.objective = candidates, model, objective
        self.group_bytes = group_bytes
        self.state = model.state_dict(keep_vars=True)
        stray = [n for n in candidates.names if n not in self.state]
        if stray:
            raise MergeInputError(
                f"tensor {stray[0]!r} of the checkpoint is not in the model's state_dict "
                f"({type(model).__name__}); {len(stray)} such tensors"
            )
        self._cache: dict[tuple[float, ...], float] = {}
        self.evaluations = 0

    @torch.no_grad()
    def load(self, weights: Sequence[float]) -> None:
        """Write the merge with ``weights`` into the resident model, tensor by tensor."""
        for name, t in self.candidates.iter_mixed(weights, group_bytes=self.group_bytes):
            self.state[name].data.copy_(t)

    def __call__(self, weights: Sequence[float]) -> float:
        """Validation loss of the merge with ``weights`` (cached)."""
        w = check_weights(weights, len(self.candidates))
        key = tuple(np.round(w, 12).tolist())
        if key not in self._cache:
            self.load(w)
            try:
                self._cache[key] = self.objective.for_weights(w)(self.model)
            except NonFiniteLossError as e:
                hot = np.flatnonzero(w)
                who = (f"candidate {self.candidates.folders[hot[0]]}" if len(hot) == 1
                       else f"the merge with weights {np.round(w, 6).tolist()}")
                raise NonFiniteLossError(f"{e} for {who}; check the validation data and candidates") from None
            self.evaluations += 1
        return self._cache[key]

    def candidate_losses(self) -> list[float]:
        """Each candidate's own loss (one-hot weights)."""
        return [self(np.eye(len(self.candidates))[i]) for i in range(len(self.candidates))]


def equal_weights(members: Sequence[int], n: int) -> np.ndarray:
    """``(n,)`` weights, 1/len(members) on ``members``, 0 elsewhere."""
    w = np.zeros(n)
    w[list(members)] = 1.0 / len(members)
    return w


def average(n: int, scorer: MergeScorer | None = None) -> SearchResult:
    w = np.full(n, 1.0 / n)
    if scorer is None:
        return SearchResult("average", w.tolist())
    return SearchResult("average", w.tolist(), scorer(w), scorer.candidate_losses())


def manual(weights: Sequence[float], scorer: MergeScorer | None = None) -> SearchResult:
    w = check_weights(weights, len(weights))
    if scorer is None:
        return SearchResult("manual", w.tolist())
    return SearchResult("manual", w.tolist(), scorer(w), scorer.candidate_losses())


def inverse_loss(scorer: MergeScorer) -> SearchResult:
    losses = np.asarray(scorer.candidate_losses())
    if (losses <= 0).any():
        raise MergeInputError(f"inverse-loss weighting needs positive losses, got {losses.tolist()}")
    w = losses**-2.0
    w /= w.sum()
    return SearchResult("inverse-loss", w.tolist(), scorer(w), losses.tolist())


def greedy(scorer: MergeScorer) -> SearchResult:
    n = len(scorer.candidates)
    losses = scorer.candidate_losses()
    members = [int(np.argmin(losses))]
    best = losses[members[0]]
    trace = [{"members": list(members), "loss": best, "accepted": True}]
    while len(members) < n:
        tries = {j: scorer(equal_weights([*members, j], n)) for j in range(n) if j not in members}
        j = min(tries, key=tries.get)
        accepted = tries[j] < best
        for k, loss in tries.items():
            trace.append({"members": sorted([*members, k]), "loss": loss, "accepted": accepted and k == j})
        if not accepted:
            break
        members.append(j)
        best = tries[j]
    w = equal_weights(members, n)
    return SearchResult("greedy", w.tolist(), scorer(w), losses, trace)


class _Mix(torch.autograd.Function):
    """``sum_i w[i] * stack[i]`` in float32 (float64 for a float64 stack), cast to ``stack``'s dtype;
    gradient for ``w`` only.

    Backward computes ``dL/dw_i = <dL/dout, stack[i]>`` from the stack itself, so no float32 copy
    of the (possibly bf16) stack is kept for the backward pass.
    """

    @staticmethod
    def forward(ctx, w: torch.Tensor, stack: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(stack)
        acc = torch.promote_types(stack.dtype, torch.float32)
        out = torch.zeros(stack.shape[1:], dtype=acc, device=stack.device)
        for i in range(stack.shape[0]):
            out.add_(stack[i].to(acc) * w[i].to(acc))
        return out.to(stack.dtype)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (stack,) = ctx.saved_tensors
        acc = torch.promote_types(stack.dtype, torch.float32)
        g = grad.to(acc)
        gw = torch.stack([(g * stack[i].to(acc)).sum() for i in range(stack.shape[0])])
        return gw.to(torch.float32), None


def varying_tensors(candidates: Candidates, group_bytes: int = GROUP_BYTES) -> list[str]:
    """Floating tensors that are not bitwise equal across all candidates (the ones a merge changes)."""
    out = []
    floats = [n for n in candidates.names if candidates.infos[n].is_float]
    for group in candidates.groups(floats, group_bytes):
        ref = {k: t.clone() for k, t in candidates.read(0, group)}
        differs = set()
        for i in range(1, len(candidates)):
            for k, t in candidates.read(i, group):
                if k not in differs and not torch.equal(ref[k], t):
                    differs.add(k)
        out += [k for k in group if k in differs]
    return out


class SoftmaxMixObjective:
    """``z -> (L(softmax(z)), dL/dz)``: the validation loss through the mixed parameters, exactly.

    The floating tensors that differ between candidates are stacked once, ``(n, *shape)`` in their
    stored dtype, on the model's device: this costs ``n`` copies of the varying part of the model.
    Tensors shared by all candidates (frozen encoders) and non-floating buffers stay as loaded.
    Gradient: ``dL/dP`` for every mixed tensor ``P`` by backprop (batch by batch), then
    ``dL/dw_i = sum_P <dL/dP, theta_i[P]>`` (:class:`_Mix`) and the softmax Jacobian by autograd.
    """

    def __init__(self, scorer: MergeScorer):
        self.scorer = scorer
        cands = scorer.candidates
        n = len(cands)
        scorer.load(np.full(n, 1.0 / n))
        self.device = next(iter(scorer.state.values())).device
        self.names = varying_tensors(cands, scorer.group_bytes)
        self.stacks = {k: torch.empty((n, *cands.infos[k].shape), dtype=scorer.state[k].dtype,
                                      device=self.device) for k in self.names}
        for i in range(n):
            for k, t in cands.read(i, self.names):
                self.stacks[k][i].copy_(t)
        for p in scorer.model.parameters():
            p.requires_grad_(False)

    @property
    def stacked_bytes(self) -> int:
        return sum(s.numel() * s.element_size() for s in self.stacks.values())

    def __call__(self, z: torch.Tensor) -> tuple[float, torch.Tensor]:
        """z ``(n,)`` float32 logits -> (loss, ``(n,)`` gradient w.r.t. z)."""
        z = z.detach().to(self.device, torch.float32).requires_grad_(True)
        w = torch.softmax(z, dim=0)
        mixed = {k: _Mix.apply(w, s) for k, s in self.stacks.items()}
        # the batches of the current weights' statistics (held fixed within the step: the gradient is
        # through the weights' tensors, not through the normalisation)
        objective = self.scorer.objective.for_weights(w.detach().cpu().double().numpy())
        loss, grads = objective.value_and_grad(self.scorer.model, mixed)
        torch.autograd.backward([mixed[k] for k in self.names], [grads[k] for k in self.names])
        return loss, z.grad.detach()


def gradient(
    scorer: MergeScorer, iterations: int = 50, lr: float = 0.05, final_lr_fraction: float = 0.01,
    progress: Callable[[int, float], None] | None = None,
) -> SearchResult:
    """Adam on softmax logits, cosine schedule from ``lr`` to ``final_lr_fraction * lr``.

    Evaluates ``iterations + 1`` points (z_0 = 0 ... z_iterations). The kept weights are re-scored
    with the exact float64 merge, and the average (z_0) is kept if it scores lower there, so the
    result never scores worse than ``average`` on the objective.
    """
    if iterations < 1:
        raise MergeInputError(f"gradient search needs at least one iteration, got {iterations}")
    n = len(scorer.candidates)
    uniform = np.full(n, 1.0 / n)
    losses = scorer.candidate_losses()
    fn = SoftmaxMixObjective(scorer)
    if not fn.names:  # all candidates are identical: every weight vector gives the same model
        return SearchResult("gradient", uniform.tolist(), scorer(uniform), losses)
    z = torch.zeros(n, dtype=torch.float32, device=fn.device, requires_grad=True)
    opt = torch.optim.Adam([z], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=iterations, eta_min=lr * final_lr_fraction)
    trace: list[dict] = []
    best_loss, best_w = math.inf, uniform
    for it in range(iterations + 1):
        loss, grad = fn(z)
        w_now = torch.softmax(z.detach(), 0).double().cpu().numpy()
        lr_now = opt.param_groups[0]["lr"]
        trace.append({"iteration": it, "weights": w_now.tolist(), "loss": loss, "lr": lr_now})
        if progress is not None:
            progress(it, loss)
        if loss < best_loss:
            best_loss, best_w = loss, w_now / w_now.sum()
        if it == iterations:
            break
        z.grad = grad
        opt.step()
        sched.step()
    del fn
    exact_best, exact_avg = scorer(best_w), scorer(uniform)
    if exact_avg <= exact_best:
        best_w, exact_best = uniform, exact_avg
    return SearchResult("gradient", best_w.tolist(), exact_best, losses, trace)
