"""Toy flow-matching policies with an exact velocity field, to exercise real-time chunking end to end.

:class:`GaussianChunkSampler` is the exact flow of a Gaussian data distribution
``x1 ~ N(mean, sigma^2 I)`` (``mean`` an ``(H, 7)`` chunk) under the project's convention
``x_tau = (1 - tau) x0 + tau x1``, ``x0 ~ N(0, I)``::

    E[x1 | x] = mean + tau sigma^2 / ((1 - tau)^2 + tau^2 sigma^2) * (x - tau mean)
    v(x, tau) = (E[x1 | x] - x) / (1 - tau)

It is linear in ``x`` (so guidance has an exact, non-zero Jacobian when ``sigma > 0``), and plain Euler
integration from noise lands near ``mean`` with spread ``~sigma``. Actions are their own normalised space
(``normalize`` is the identity, ``unnormalize`` clips to the controller bounds [-1, 1]).

:class:`ChunkFlowPolicy` wraps any ``mean_fn(obs) -> (H, 7)`` as a
:class:`wam.core.policy_interface.FlowPolicy`
(``horizon`` declared, ``cameras = ()``, ``infer = sample_flow(flow_sampler(obs))``; the noise generator is
seeded per episode from ``seed`` and the first observation's state, so episodes reproduce whatever ran
before them). :func:`oracle_chunks` builds one whose mean chunk is the scripted oracle's current action
repeated ``H`` times (a zero-order-hold forecast): a reactive chunked policy that needs no training,
degrades under latency like a real one (its chunks go stale) and reads the live simulator
(:meth:`attach`; staleness therefore does not apply to it). Spec:
``--policy 'eval.toy_flow:oracle_chunks?H=8&sigma=0.05&steps=10&seed=0'``.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np

from wam.core.policy_interface import ACTION_DIM, Observation, sample_flow


class GaussianChunkSampler:
    """The exact flow toward ``N(mean, sigma^2 I)`` (module docstring); one query's :class:`FlowSampler`."""

    def __init__(self, mean: np.ndarray, sigma: float, steps: int, generator=None):
        import torch

        if sigma < 0 or steps < 1:
            raise ValueError(f"GaussianChunkSampler: need sigma >= 0 and steps >= 1, got {sigma}, {steps}")
        self.mean = torch.as_tensor(np.asarray(mean, dtype=np.float32))
        self.horizon, self.action_dim = self.mean.shape
        self.sigma = float(sigma)
        self.steps = int(steps)
        self.generator = generator

    def noise(self):
        import torch

        return torch.randn(self.horizon, self.action_dim, generator=self.generator)

    def features(self) -> np.ndarray:
        """The toy's stand-in for a policy's pooled encoding: the target chunk's mean action ``(D,)``."""
        return self.mean.mean(0).numpy().astype(np.float32)

    def posterior_mean(self, x, tau: float):
        """``E[x1 | x_tau = x]`` ``(H, D)``."""
        s2 = self.sigma**2
        gain = tau * s2 / ((1.0 - tau) ** 2 + tau**2 * s2)
        return self.mean + gain * (x - tau * self.mean)

    def velocity(self, x, tau: float):
        return (self.posterior_mean(x, tau) - x) / (1.0 - tau)

    def time_grid(self):
        import torch

        return torch.linspace(0.0, 1.0, self.steps + 1)

    def normalize(self, actions: np.ndarray):
        import torch

        return torch.as_tensor(np.asarray(actions, dtype=np.float32))

    def unnormalize(self, x) -> np.ndarray:
        return np.clip(x.detach().cpu().numpy().astype(np.float32), -1.0, 1.0)


class ChunkFlowPolicy:
    """A :class:`wam.core.policy_interface.FlowPolicy` sampling around ``mean_fn(obs)`` (module docstring)."""

    cameras: tuple[str, ...] = ()

    def __init__(
        self,
        mean_fn: Callable[[Observation], np.ndarray],
        horizon: int,
        sigma: float = 0.0,
        steps: int = 10,
        seed: int = 0,
    ):
        if horizon < 1:
            raise ValueError(f"ChunkFlowPolicy: horizon must be >= 1, got {horizon}")
        self.mean_fn = mean_fn
        self.horizon = int(horizon)
        self.sigma = float(sigma)
        self.steps = int(steps)
        self.seed = int(seed)
        self._generator = None

    def reset(self, task: str) -> None:
        self._generator = None

    def flow_sampler(self, obs: Observation) -> GaussianChunkSampler:
        import torch

        if self._generator is None:  # first query of the episode: seed from where it starts
            state = np.asarray(obs.state, dtype=np.float32).tobytes()
            self._generator = torch.Generator().manual_seed(zlib.crc32(state) ^ self.seed)
        mean = np.asarray(self.mean_fn(obs), dtype=np.float32)
        if mean.shape != (self.horizon, ACTION_DIM):
            raise ValueError(f"ChunkFlowPolicy: mean_fn returned {mean.shape}, expected ({self.horizon}, 7)")
        return GaussianChunkSampler(mean, self.sigma, self.steps, self._generator)

    def infer(self, obs: Observation) -> np.ndarray:
        return sample_flow(self.flow_sampler(obs))


class OracleChunkPolicy(ChunkFlowPolicy):
    """The oracle's current action held for ``H`` steps, as a Gaussian flow (module docstring)."""

    def __init__(self, horizon: int = 8, sigma: float = 0.0, steps: int = 10, seed: int = 0):
        from eval.oracle import OraclePolicy

        self.oracle = OraclePolicy()
        super().__init__(self._held, horizon, sigma, steps, seed)

    def attach(self, env) -> None:
        self.oracle.attach(env)

    def reset(self, task: str) -> None:
        super().reset(task)
        self.oracle.reset(task)

    def _held(self, obs: Observation) -> np.ndarray:
        action = np.asarray(self.oracle.infer(obs), dtype=np.float32)[0]
        return np.repeat(action[None], self.horizon, axis=0)


def oracle_chunks(H: int = 8, sigma: float = 0.0, steps: int = 10, seed: int = 0) -> OracleChunkPolicy:
    """``--policy 'eval.toy_flow:oracle_chunks?H=8&sigma=0&steps=10&seed=0'``."""
    return OracleChunkPolicy(horizon=H, sigma=sigma, steps=steps, seed=seed)
