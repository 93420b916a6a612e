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

Per-token times: a model whose action tokens each cover ``patch`` steps gives a token ``tau = 1`` only when
all of its steps are in the prefix; a token the prefix ends inside keeps the sample's ``tau`` with its
committed steps clean (training and inference build it the same way, so they match). Shapes: ``B`` samples,
``H`` chunk steps, ``A`` action dims, ``N = H / patch`` tokens.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from wam.core.flow_matching import euler_step


def sample_delays(
    batch: int, max_delay: int, decay: float = 0.0, generator: torch.Generator | None = None
) -> torch.Tensor:
    """``(batch,)`` int64 delays in ``{0 .. max_delay}``: uniform at ``decay = 0``, else ``∝ exp(-decay d)``.
    """
    if max_delay < 0:
        raise ValueError(f"max_delay must be >= 0, got {max_delay}")
    weights = torch.exp(-float(decay) * torch.arange(max_delay + 1, dtype=torch.float64))
    return torch.multinomial(weights, batch, replacement=True, generator=generator)


def prefix_mask(delays: torch.Tensor, horizon: int) -> torch.Tensor:
    """``(B, H)`` bool: step ``i`` of sample ``b`` is in its committed prefix (``i < delays[b]``)."""
    return torch.arange(horizon, device=delays.device)[None, :] < delays.reshape(-1, 1)


def token_times(tau: torch.Tensor, prefix: torch.Tensor, patch: int) -> torch.Tensor:
    """``(B, N)`` per-token flow times: 1 for a token whose ``patch`` steps are all in ``prefix (B, H)``,
    the sample's ``tau (B,)`` otherwise."""
    b, h = prefix.shape
    clean = prefix.reshape(b, h // patch, patch).all(-1)
    return torch.where(
        clean, torch.ones_like(clean, dtype=tau.dtype), tau.reshape(-1, 1).expand(b, h // patch)
    )


def inpaint(x: torch.Tensor, clean: torch.Tensor, prefix: torch.Tensor) -> torch.Tensor:
    """``x (B, H, A)`` with the prefix steps (``prefix (B, H)``) replaced by ``clean (B, H, A)``."""
    return torch.where(prefix[..., None], clean, x)


def prefixed_euler(
    velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    noise: torch.Tensor,
    grid: torch.Tensor,
    committed: torch.Tensor,
    patch: int,
) -> torch.Tensor:
    """Euler integration of one chunk that continues ``committed (d, A)`` (normalised, ``d < H``).

    velocity(x (H, A), token_tau (N,)) -> (H, A); noise ``(H, A)``; grid: increasing times from 0 to 1.
    Returns ``(H, A)`` whose first ``d`` rows are ``committed`` exactly.
    """
    h = noise.shape[0]
    d = int(committed.shape[0])
    if d >= h:
        raise ValueError(f"a committed prefix of {d} actions leaves nothing to sample in a chunk of {h}")
    prefix = prefix_mask(torch.tensor([d]), h)  # (1, H)
    clean = torch.zeros_like(noise)
    clean[:d] = committed.to(noise.dtype)
    x = noise
    times = [float(t) for t in grid]
    for tau, nxt in zip(times[:-1], times[1:], strict=False):
        x = inpaint(x[None], clean[None], prefix)[0]
        token_tau = token_times(torch.tensor([tau]), prefix, patch)[0]
        x = euler_step(x, velocity(x, token_tau).to(x.dtype), tau, nxt)
    return inpaint(x[None], clean[None], prefix)[0]
