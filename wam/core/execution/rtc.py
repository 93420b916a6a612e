"""Inference-time real-time chunking ([RTC]) for flow-matching policies: guided inpainting of the next chunk.

Convention (the project's, :mod:`wam.core.flow_matching`): ``x_tau = (1 - tau) x0 + tau x1``, tau = 0 noise,
tau = 1 data, ``dx/dtau = v(x, tau)``. The denoised estimate at ``tau`` is ``x1_hat = x + (1 - tau) v``.

Timeline: that of :class:`~wam.core.execution.naive_async.NaiveAsync` (a query every ``s`` steps, the new
chunk takes over at its arrival position). What changes is the sampling of the new chunk: the previous
chunk's unexecuted tail, aligned to the new chunk (new position ``j`` <-> previous position
``offset + j``, ``offset`` = steps from the previous chunk's origin to this query, ``s`` on schedule) and
zero-padded to ``H``, is the guidance *target*; :func:`prefix_weights` (the schedules of [kinetix]'s
``get_prefix_weights``) weights it per position: 1 on the committed prefix ``[0, d)`` (positions the
previous chunk executes while this query is in flight), a schedule over the editable overlap
``[d, H - offset)``, 0 on the unconstrained rest. Each Euler step
uses :func:`guided_velocity`::

    v_guided = v + w(tau) * J^T ((target - x1_hat) * W),   J = d x1_hat / d x,   w(tau) = guidance_weight

(one vector-Jacobian product, i.e. a backward pass through the velocity network per denoising step;
``w(tau)`` clipped at ``beta = 5`` as in [kinetix]).
Guidance *adds* ``J^T (target - x1_hat)``, the direction that moves ``x1_hat`` toward the target in the
tau = 0-noise convention; a port from a tau = 1-noise code flips this sign (see the linear-field test).

Choices [RTC] and [LIBERO-LQ] leave open, made here:

* Parameters: ``rtc:execute=s,schedule=zeros|ones|linear|exp,beta=5``; ``schedule=zeros`` is
  [LIBERO-LQ]'s RTC-Zero, i.e. the editable overlap *released* (only the committed prefix guides);
  ``exp`` (the default, RTC-Exp) *retains* it with exponentially decaying weights. ``beta`` clips the
  guidance weight.
* The first chunk of an episode (nothing to continue) and a query whose previous chunk has no
  unexecuted tail are sampled unguided (:func:`wam.core.policy_interface.sample_flow`).
* The expected delay ``d`` sets the committed prefix. With a fixed delay it is exact. Under a measured
  latency it is the previous call's measured delay; the chunk still takes over at the position of its
  real arrival, so a call slower than expected executes positions that were only softly guided.
* The guidance target is the previous chunk as executed (unnormalised, clipped to the controller bounds),
  mapped back through the sampler's :meth:`~wam.core.policy_interface.FlowSampler.normalize`.
* Each guided query is a replanning boundary (:mod:`wam.core.execution.routing`): a ``decider`` may RELEASE
  the overlap there (the weights of ``schedule=zeros`` for that query); RETAIN keeps the configured schedule.
"""

from __future__ import annotations

import math

import numpy as np

from wam.core.execution.base import ExecutionConfigError
from wam.core.execution.naive_async import NaiveAsync
from wam.core.execution.routing import Boundary, RoutedContinuation, pooled_features
from wam.core.flow_matching import euler_integrate

SCHEDULES = ("zeros", "ones", "linear", "exp")
DEFAULT_BETA = 5.0


def prefix_weights(horizon: int, delay: int, execute: int, schedule: str) -> np.ndarray:
    """Guidance weights ``(H,) float32`` over the positions of the new chunk.

    With ``start = min(d, H - s)`` and ``end = H - s`` (the previous chunk's tail covers ``[0, end)``):
    ``ones``: 1 below ``end``; ``zeros``: 1 below ``start``; ``linear``: 1 below ``start``, then a ramp
    ``(start - 1 - i) / (end - start + 1) + 1`` down to 0 at ``end``; ``exp``: the linear ramp ``w``
    mapped through ``w (e^w - 1) / (e - 1)``; every schedule is 0 from ``end`` on. E.g. ``H=10, d=2,
    s=4, linear``: ``1 1 .8 .6 .4 .2 0 0 0 0``.
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"prefix_weights: schedule {schedule!r} is not one of {SCHEDULES}")
    if horizon < 1 or delay < 0 or not 0 <= execute <= horizon:
        raise ValueError(
            f"prefix_weights: need H >= 1, d >= 0 and 0 <= s <= H; got H={horizon}, d={delay}, s={execute}"
        )
    end = horizon - execute
    start = min(delay, end)
    i = np.arange(horizon, dtype=np.float64)
    if schedule == "ones":
        w = np.ones(horizon)
    elif schedule == "zeros":
        w = (i < start).astype(np.float64)
    else:
        w = np.clip((start - 1 - i) / (end - start + 1) + 1, 0.0, 1.0)
        if schedule == "exp":
            w = w * np.expm1(w) / (math.e - 1)
    return np.where(i >= end, 0.0, w).astype(np.float32)


def guidance_weight(tau: float, max_weight: float) -> float:
    """``min(beta, ((1 - tau) / tau) * (tau^2 + (1 - tau)^2) / (1 - tau)^2)``; ``beta`` at tau = 0 or 1.

    The unclipped value simplifies to ``(tau^2 + (1 - tau)^2) / (tau (1 - tau))``: 2 at tau = 0.5,
    growing without bound toward either end, so ``beta`` binds early and late in sampling.
    """
    tau = float(tau)
    if tau <= 0.0 or tau >= 1.0:
        return float(max_weight)
    c = (1.0 - tau) / tau
    inv_r2 = (tau**2 + (1.0 - tau) ** 2) / (1.0 - tau) ** 2
    return float(min(max_weight, c * inv_r2))


def guided_velocity(velocity_fn, x, tau: float, target, weights, max_weight: float):
    """The guided velocity ``(H, D)`` at ``(x, tau)`` (module docstring).

    velocity_fn: ``(H, D) tensor, tau -> (H, D) tensor``, differentiable in x; x: ``(H, D)`` current
    sample; target: ``(H, D)`` the previous chunk's tail in the sampler's space, zero-padded; weights:
    ``(H,)`` from :func:`prefix_weights`; max_weight: ``beta``. Returns a detached tensor.
    """
    import torch

    x = x.detach().requires_grad_(True)
    target = torch.as_tensor(target, dtype=x.dtype, device=x.device)
    w = torch.as_tensor(weights, dtype=x.dtype, device=x.device).reshape(-1, *([1] * (x.ndim - 1)))
    with torch.enable_grad():
        v = velocity_fn(x, tau)
        x1_hat = x + (1.0 - tau) * v
        error = ((target - x1_hat) * w).detach()
        (correction,) = torch.autograd.grad(x1_hat, x, grad_outputs=error)
    return (v + guidance_weight(tau, max_weight) * correction).detach()


class RTC(RoutedContinuation, NaiveAsync):
    """Real-time chunking on the naive-async timeline; needs a ``FlowPolicy`` (module docstring)."""

    name = "rtc"
    params = {"execute": None, "schedule": "exp", "beta": DEFAULT_BETA}
    #: the overlap retained ([RTC]'s default, [LIBERO-LQ]'s RETAIN) and released ([LIBERO-LQ]'s RELEASE)
    latency_study = {"rtc": "rtc:execute={s},schedule=exp", "rtc_zero": "rtc:execute={s},schedule=zeros"}
    needs_velocity = True

    def _check(self, horizon: int | None) -> None:
        super()._check(horizon)
        if self.options["schedule"] not in SCHEDULES:
            raise ExecutionConfigError(
                f"{self.name}: schedule={self.options['schedule']!r} is not one of {SCHEDULES}"
            )
        beta = float(self.options["beta"])
        if not (math.isfinite(beta) and beta >= 0):
            raise ExecutionConfigError(f"{self.name}: beta={beta} must be finite and >= 0")

    def fixed_release(self) -> bool:
        return self.options["schedule"] == "zeros"

    def _produce(self, policy, obs, step: int, delay: int) -> np.ndarray:
        from wam.core.policy_interface import sample_flow

        sampler = policy.flow_sampler(obs)
        cur = self._current
        offset = None if cur is None else step - cur.origin
        if cur is None or offset >= len(cur.chunk):
            return sample_flow(sampler)
        tail = cur.chunk[offset:]
        release = self.route(Boundary(step, tail, int(sampler.horizon), pooled_features(sampler)))
        schedule = "zeros" if release else self.options["schedule"]
        return self.guided_sample(sampler, tail, delay, offset, schedule)

    def guided_sample(
        self, sampler, tail: np.ndarray, delay: int, offset: int, schedule: str | None = None
    ) -> np.ndarray:
        """Sample ``(H, 7)`` guided toward ``tail`` (``(n, 7)``, the previous chunk from ``offset`` on), with
        ``schedule`` (default: the configured one)."""
        import torch

        horizon = int(sampler.horizon)
        n = min(len(tail), horizon)
        schedule = self.options["schedule"] if schedule is None else schedule
        weights = prefix_weights(horizon, max(int(delay), 0), horizon - n, schedule)
        target = torch.zeros(horizon, int(sampler.action_dim))
        target[:n] = torch.as_tensor(sampler.normalize(np.asarray(tail[:n])), dtype=torch.float32)
        beta = float(self.options["beta"])

        def guided(x, tau: float):
            goal = target.to(dtype=x.dtype, device=x.device)
            return guided_velocity(sampler.velocity, x, tau, goal, weights, beta)

        return sampler.unnormalize(euler_integrate(sampler, guided).detach())
