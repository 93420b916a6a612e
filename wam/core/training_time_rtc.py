"""Training-time real-time chunking: [LIBERO-LQ] Table 1's "Training-time RTC", after [LeRobot]'s.

The policy learns to continue a committed prefix instead of being guided toward it at inference ([RTC]):

* **Training.** Each sample draws a delay ``d`` in ``{0 .. D}`` (uniform, or ``p(d) ∝ exp(-decay d)``);
  the first ``d`` actions of the chunk are the prefix: they enter the network *clean* (their values are
  those of the data, their flow time ``tau = 1``, the clean end in the project's convention,
  :mod:`wam.core.flow_matching`), and the loss is the mean over the other real steps only. ``d = 0`` is
  ordinary flow matching.
* **Inference.** The ``d`` actions committed while the query is in flight are known: Euler integration
  from noise *hard-inpaints* them (they are reset to their clean values before every velocity call, and
  the output's first ``d`` actions are exactly them), the same per-token times as in training.

Per-token times (:func:`start_times` with no ramp, then :func:`schedule_times`): a model whose action tokens
each cover ``patch`` steps gives a token ``tau = 1`` only when all of its steps are in the prefix; a token the
prefix ends inside keeps the sample's ``tau`` with its committed steps clean (training and inference build it
the same way, so they match). Shapes: ``B`` samples, ``H`` chunk steps, ``A`` action dims, ``N = H / patch``
tokens.

**Legato-style continuation** (no public code exists; this is the interpretation). Denoising starts from a
schedule-shaped mixture of the known continuation and noise: per token, a start time ``tau0`` is 1 on the
tokens the committed prefix fills, ``1 - k / (r + 1)`` on the ``k = 1 .. r`` tokens of a ramp over the
editable overlap (the first token after the full prefix tokens is ramp token 1, so a token the prefix ends
inside is in the ramp), 0 after (:func:`start_times`). Each token then runs its own clock from ``tau0`` to 1
while a global time ``s`` goes from 0 to 1, ``tau = tau0 + s (1 - tau0)``, and the position is the straight-
path mixture ``x = (1 - tau) noise + tau y`` with ``y`` the known continuation; the velocity target is ``y -
noise`` at every position, evaluated at the token's own time, and the integrator advances token ``j`` by ``(1
- tau0_j) ds`` (:func:`continuation_euler`). Training draws ``d`` and ``r`` per sample, ``y`` the
demonstration itself, so training and inference follow the same per-position dynamics and the model reads
``d`` and ``r`` from the per-token times. ``r = 0`` releases the overlap: training-time RTC exactly."""

from __future__ import annotations

from collections.abc import Callable

import torch


def sample_delays(
    batch: int, max_delay: int, decay: float = 0.0, generator: torch.Generator | None = None
) -> torch.Tensor:
    """``(batch,)`` int64 delays in ``{0 .. max_delay}``: uniform at ``decay = 0``, else ``∝ exp(-decay d)``.
    """
    if max_delay < 0:
        raise ValueError(f"max_delay must be >= 0, got {max_delay}")
    device = generator.device if generator is not None else "cpu"  # drawn on the generator's device
    weights = torch.exp(-float(decay) * torch.arange(max_delay + 1, dtype=torch.float64, device=device))
    return torch.multinomial(weights, batch, replacement=True, generator=generator)


def prefix_mask(delays: torch.Tensor, horizon: int) -> torch.Tensor:
    """``(B, H)`` bool: step ``i`` of sample ``b`` is in its committed prefix (``i < delays[b]``)."""
    return torch.arange(horizon, device=delays.device)[None, :] < delays.reshape(-1, 1)


def inpaint(x: torch.Tensor, clean: torch.Tensor, prefix: torch.Tensor) -> torch.Tensor:
    """``x (B, H, A)`` with the prefix steps (``prefix (B, H)``) replaced by ``clean (B, H, A)``."""
    return torch.where(prefix[..., None], clean, x)


def start_times(delays: torch.Tensor, ramps: torch.Tensor, horizon: int, patch: int) -> torch.Tensor:
    """``(B, N)`` start times ``tau0`` of the Legato-style schedule (module docstring): 1 on the tokens the
    ``delays (B,)`` committed steps fill, ``1 - k / (r + 1)`` on the ``k = 1 .. r`` ramp tokens after them
    (``ramps (B,)`` tokens), 0 after."""
    n = horizon // patch
    j = torch.arange(n, device=delays.device)[None, :]
    full = (delays // patch).reshape(-1, 1)  # tokens whose steps are all committed
    r = ramps.reshape(-1, 1).to(torch.float32)
    k = (j - full + 1).to(torch.float32)  # 1 on the first token after the full prefix tokens
    ramp = torch.where((k >= 1) & (k <= r), 1.0 - k / (r + 1.0), torch.zeros_like(k))
    return torch.where(j < full, torch.ones_like(ramp), ramp)


def schedule_times(tau0: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Per-token times ``tau0 + s (1 - tau0)`` at global time ``s (B,)``: each token's own clock."""
    return tau0 + s.reshape(-1, 1) * (1.0 - tau0)


def continuation_euler(
    velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    noise: torch.Tensor,
    grid: torch.Tensor,
    committed: torch.Tensor,
    patch: int,
    known: torch.Tensor | None = None,
    ramp: int = 0,
) -> torch.Tensor:
    """Euler integration of one chunk that continues ``committed (d, A)`` and starts its next ``ramp`` tokens
    from ``known (H, A)`` (the previous chunk, aligned; rows before ``d`` unused) mixed with the noise by the
    schedule (module docstring). ``ramp = 0`` is :func:`prefixed_euler`. Returns ``(H, A)``, its first ``d``
    rows ``committed`` exactly."""
    h = noise.shape[0]
    d = int(committed.shape[0])
    if d >= h:
        raise ValueError(f"a committed prefix of {d} actions leaves nothing to sample in a chunk of {h}")
    if ramp and known is None:
        raise ValueError("a ramp over the overlap needs the known continuation (known)")
    prefix = prefix_mask(torch.tensor([d]), h)
    clean = torch.zeros_like(noise)
    clean[:d] = committed.to(noise.dtype)
    tau0 = start_times(torch.tensor([d]), torch.tensor([ramp]), h, patch)[0]  # (N,)
    t0 = tau0.repeat_interleave(patch)[:, None].to(noise.dtype)  # (H, 1)
    x = noise if not ramp else (1 - t0) * noise + t0 * known.to(noise.dtype)
    times = [float(t) for t in grid]
    for s, nxt in zip(times[:-1], times[1:], strict=False):
        x = inpaint(x[None], clean[None], prefix)[0]
        token_tau = schedule_times(tau0[None], torch.tensor([s]))[0]
        x = x + ((nxt - s) * (1 - t0)) * velocity(x, token_tau).to(x.dtype)
    return inpaint(x[None], clean[None], prefix)[0]


def prefixed_euler(
    velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    noise: torch.Tensor,
    grid: torch.Tensor,
    committed: torch.Tensor,
    patch: int,
) -> torch.Tensor:
    """Euler integration of one chunk that continues ``committed (d, A)`` (normalised, ``d < H``): the
    committed actions hard-inpainted, the rest from noise (training-time RTC; :func:`continuation_euler`
    with no ramp).

    velocity(x (H, A), token_tau (N,)) -> (H, A); noise ``(H, A)``; grid: increasing times from 0 to 1.
    Returns ``(H, A)`` whose first ``d`` rows are ``committed`` exactly.
    """
    return continuation_euler(velocity, noise, grid, committed, patch)
