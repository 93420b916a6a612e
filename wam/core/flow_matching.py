"""Flow matching with one time convention for the whole project ([WAM-AC] Eq. 1; [FlowMatching]).

    x_tau = (1 - tau) * x0 + tau * x1,   x0 ~ N(0, I) noise,  x1 data,  tau in [0, 1]
    velocity target  v = x1 - x0;  sampling integrates dx/dtau = v(x, tau) from tau = 0 (noise) to 1 (data).

So tau = 0 is pure noise and tau = 1 is clean data; clean conditioning tokens carry tau = 1. Wan's own
timestep ([Wan2.2]) runs the other way (0 = clean, 1000 = noise): :func:`to_wan_timestep` maps tau to it
so a pretrained backbone sees the noise levels it was trained on. Real-time chunking and every other
sampler in the project import these functions rather than re-deriving the convention.

Time sampling (:func:`sample_time`):
  ``"uniform"``: tau ~ U[0, 1) ([WAM-AC] Eq. 1).
  ``"shifted"``: Wan's timestep shift ([Wan2.2]). With the noise level sigma = 1 - tau drawn uniformly,
  the shifted level is ``shift * sigma / (1 + (shift - 1) * sigma)``; shift 5 (Wan's default) spends
  most samples at high noise. :func:`time_grid` uses the same map for the inference schedule.
  ``"beta"``: pi0's [pi0] Beta(1.5, 1) on the noise level ``1 - tau`` (scaled by 0.999, so tau > 0), drawn
  by inverting its CDF ``x^1.5`` (one uniform draw per time, seedable like the others).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import torch

if TYPE_CHECKING:
    from wam.core.policy_interface import FlowSampler

TimeSampling = Literal["uniform", "shifted", "beta"]
WAN_NUM_TRAIN_TIMESTEPS = 1000.0


def interpolate(x0: torch.Tensor, x1: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """``x_tau = (1 - tau) x0 + tau x1``; ``tau`` broadcasts against ``x0`` from the left.

    x0, x1: ``(B, ...)`` noise and data of the same shape. tau: ``(B,)`` or any shape that is a prefix
    of ``x0.shape`` (e.g. ``(B, n_blocks)`` for ``(B, n_blocks, H, 7)``), in [0, 1].
    """
    if x0.shape != x1.shape:
        raise ValueError(f"interpolate: noise {tuple(x0.shape)} and data {tuple(x1.shape)} differ in shape")
    t = _expand(tau, x0)
    return (1.0 - t) * x0 + t * x1


def velocity_target(x0: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
    """The constant velocity ``x1 - x0`` of the straight path from noise ``x0`` to data ``x1``."""
    return x1 - x0


def shift_sigma(sigma: torch.Tensor, shift: float) -> torch.Tensor:
    """Wan's timestep shift of a noise level ``sigma`` in [0, 1] (1 = noise): ``s σ / (1 + (s - 1) σ)``."""
    if shift <= 0:
        raise ValueError(f"shift must be > 0, got {shift}")
    return shift * sigma / (1.0 + (shift - 1.0) * sigma)


def sample_time(
    shape: tuple[int, ...],
    kind: TimeSampling = "uniform",
    shift: float = 5.0,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Training times ``tau`` of ``shape`` (float32, in [0, 1]; 0 = noise, 1 = data).

    Drawn on ``generator``'s device (CPU when None) and moved to ``device``, so a seeded CPU generator
    gives the same times on any device.
    """
    gen_device = generator.device if generator is not None else "cpu"
    u = torch.rand(shape, generator=generator, device=gen_device, dtype=torch.float32)
    if kind == "uniform":
        tau = u
    elif kind == "shifted":
        tau = 1.0 - shift_sigma(u, shift)
    elif kind == "beta":
        tau = 1.0 - 0.999 * u.pow(1.0 / 1.5)
    else:
        raise ValueError(f"time sampling {kind!r}: expected 'uniform', 'shifted' or 'beta'")
    return tau.to(device) if device is not None else tau


def sample_noise(
    shape: tuple[int, ...],
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Standard normal noise ``x0`` of ``shape``, drawn on ``generator``'s device then moved."""
    gen_device = generator.device if generator is not None else "cpu"
    x = torch.randn(shape, generator=generator, device=gen_device, dtype=torch.float32)
    return x.to(device=device, dtype=dtype) if device is not None else x.to(dtype)


def time_grid(steps: int, shift: float = 1.0, device: torch.device | str | None = None) -> torch.Tensor:
    """``(steps + 1,)`` increasing times from 0 (noise) to 1 (data) for an Euler sampler.

    shift 1 gives a uniform grid; shift > 1 (Wan samples with 5) puts more grid points at high noise
    (small steps near tau = 0, larger ones near the data), the same map as ``sample_time("shifted")``.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    sigma = torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float32, device=device)
    return 1.0 - shift_sigma(sigma, shift)


def euler_step(x: torch.Tensor, velocity: torch.Tensor, tau: float, tau_next: float) -> torch.Tensor:
    """One explicit Euler step of ``dx/dtau = v``: ``x + (tau_next - tau) v``."""
    return x + (tau_next - tau) * velocity


Velocity = Callable[[torch.Tensor, float], torch.Tensor]


def euler_integrate(sampler: FlowSampler, velocity: Velocity | None = None) -> torch.Tensor:
    """The one Euler integrator: from ``sampler.noise()`` over ``sampler.time_grid()``; ``(H, A)`` normalised.

    ``velocity(x, tau)`` defaults to ``sampler.velocity``; a latency-aware sampler passes a guided one (RTC).
    Gradients are not switched off here: callers that want none wrap the call in ``torch.no_grad()``.
    """
    v = velocity or sampler.velocity
    x = sampler.noise()
    grid = [float(t) for t in sampler.time_grid()]
    for tau, nxt in zip(grid[:-1], grid[1:], strict=False):
        x = euler_step(x, v(x, tau).to(x.dtype), tau, nxt)
    return x


def to_wan_timestep(tau: torch.Tensor) -> torch.Tensor:
    """Our tau (0 = noise, 1 = data) -> Wan's timestep ``(1 - tau) * 1000`` (0 = clean, 1000 = noise)."""
    return (1.0 - tau) * WAN_NUM_TRAIN_TIMESTEPS


def _expand(tau: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    tau = torch.as_tensor(tau, dtype=like.dtype, device=like.device)
    if tau.ndim > like.ndim or tuple(like.shape[: tau.ndim]) != tuple(tau.shape):
        raise ValueError(
            f"tau of shape {tuple(tau.shape)} does not broadcast from the left against {tuple(like.shape)}"
        )
    return tau.reshape(*tau.shape, *([1] * (like.ndim - tau.ndim)))
