"""``StateFlowPolicy``: a trained privileged-state flow policy as a
:class:`wam.core.policy_interface.FlowPolicy`.

It renders nothing (``cameras = ()``) and asks the runner for the privileged scene state
(``environment_state = True``); per query it encodes the observation once and integrates the action expert's
velocity from noise to an ``(H, 7)`` chunk with ``inference_steps`` Euler steps, then unnormalises it with the
checkpoint's ``norm_stats.json`` and clips it to the controller's bounds [-1, 1].

Sampling is deterministic for a seed: the noise generator is re-seeded with ``seed`` at every ``reset``, so an
episode's chunks depend on the seed and the observations only (not on what ran before in the process).
``flow_sampler(obs)`` exposes the velocity function for guided samplers (real-time chunking). A checkpoint
trained with ``rtc_max_delay`` D > 0 also continues a committed prefix: ``infer_prefixed(obs, committed)``
(``committed (d, 7)`` raw actions, ``d <= D``) samples the chunk with them hard-inpainted, so its first ``d``
actions are exactly ``committed`` (``--execution rtc_trained``, :mod:`wam.core.training_time_rtc`). A
checkpoint trained with ``vlash_max_offset`` D > 0 predicts from the state the robot will be in when the chunk
takes over: ``infer_ahead(obs, committed)`` rolls ``obs.state`` forward through ``committed (d, 7)``
(:func:`wam.core.osc_rollforward.roll_forward`) and returns the chunk meant for step ``t + d`` on
(``--execution vlash``).

For the continuation router ([LIBERO-LQ]'s ACR, :mod:`wam.core.execution.acr`) a sampler's ``features()`` is
the pooled encoding of its observation (``(dim,)``, from the encoding the query made), ``fingerprint`` the
checkpoint's content hash (set by ``from_checkpoint``), and ``rng_state()`` / ``set_rng_state()`` let a forked
rollout (:mod:`eval.forks`) resume the noise where the fork begins.

Bad input is a named ``ValueError``: an instruction the checkpoint was not trained on (at ``reset``), scene
objects that differ from the checkpoint's, or an observation without ``environment_state``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from data.features import ACTION
from data.normalize import FeatureStats, load_stats, normalize, unnormalize
from wam.core import checkpoint_folder as ckpt
from wam.core.flow_matching import sample_noise, time_grid
from wam.core.osc_rollforward import roll_forward
from wam.core.policy_interface import Observation, sample_flow
from wam.core.training_time_rtc import continuation_euler
from wam.policies.privileged_state import ObservationBatcher
from wam.policies.state_flow_policy.model import Context, StateFlowModel


@dataclass
class StateFlowSampler:
    """One query's :class:`wam.core.policy_interface.FlowSampler` over the model's normalised action space."""

    model: StateFlowModel
    context: Context
    generator: torch.Generator
    action_stats: FeatureStats
    steps: int

    @property
    def horizon(self) -> int:
        return self.model.config.horizon

    @property
    def action_dim(self) -> int:
        return self.model.config.action_dim

    def noise(self) -> torch.Tensor:
        return sample_noise((self.horizon, self.action_dim), generator=self.generator)

    def features(self) -> np.ndarray:
        """The observation's pooled encoding ``(dim,) float32`` (:meth:`Context.pooled`; no second pass)."""
        return self.context.pooled()[0].detach().cpu().numpy().astype(np.float32)

    def velocity(self, x: torch.Tensor, tau: float) -> torch.Tensor:
        return self.model.velocity(x[None], torch.tensor([float(tau)]), self.context)[0]

    def token_velocity(self, x: torch.Tensor, token_tau: torch.Tensor) -> torch.Tensor:
        """``v`` for ``x (H, 7)`` with one flow time per action token, ``token_tau (N,)``."""
        return self.model.velocity(x[None], token_tau[None], self.context)[0]

    def time_grid(self) -> torch.Tensor:
        return time_grid(self.steps)

    def normalize(self, actions: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(normalize(np.asarray(actions, dtype=np.float32), self.action_stats))

    def unnormalize(self, x: torch.Tensor) -> np.ndarray:
        raw = unnormalize(x.detach().cpu().numpy().astype(np.float32), self.action_stats)
        return np.clip(raw, -1.0, 1.0).astype(np.float32)


class StateFlowPolicy:
    """See the module docstring."""

    cameras: tuple[str, ...] = ()
    environment_state = True

    def __init__(
        self, model: StateFlowModel, stats: dict[str, FeatureStats], seed: int = 0, steps: int | None = None
    ):
        self.model = model.eval()
        self.config = model.config
        self.batch = ObservationBatcher(self.config, stats, type(self).__name__)  # obs -> model batch (B = 1)
        self.action_stats = stats[ACTION]
        self.seed = int(seed)
        self.steps = int(steps or self.config.inference_steps)
        self.horizon = self.config.horizon
        self.goal_progress = self.config.goal_progress  # asks the runner for Observation.goal_progress
        self.trained_max_delay = self.config.rtc_max_delay  # D of training-time RTC (0: not trained for it)
        self.trained_max_ramp = self.config.rtc_max_ramp  # R of the Legato-style ramp (tokens)
        self.vlash_max_offset = self.config.vlash_max_offset  # D of VLASH (0: not trained for it)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.fingerprint: str | None = None  # the checkpoint's model_fingerprint (from_checkpoint sets it)
        self.feature_dim = self.config.dim  # the size of a sampler's features(), what a router reads as z_k

    @classmethod
    def from_checkpoint(cls, path: str | Path, seed: int = 0, steps: int | None = None) -> StateFlowPolicy:
        path = Path(path)
        policy = cls(
            StateFlowModel.from_pretrained(path), load_stats(path / ckpt.NORM_STATS), seed=seed, steps=steps
        )
        policy.fingerprint = ckpt.model_fingerprint(path)
        return policy

    def rng_state(self) -> torch.Tensor:
        """The noise generator's state (a forked rollout restores it where the fork begins)."""
        return self.generator.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)

    def reset(self, task: str) -> None:
        self.batch.reset(task)
        self.generator.manual_seed(self.seed)

    def flow_sampler(self, obs: Observation) -> StateFlowSampler:
        return self._sampler(self.batch(obs))

    def _sampler(self, batch: dict[str, torch.Tensor]) -> StateFlowSampler:
        with torch.no_grad():
            context = self.model.encode(batch)
        return StateFlowSampler(self.model, context, self.generator, self.action_stats, self.steps)

    def infer_ahead(self, obs: Observation, committed: np.ndarray) -> np.ndarray:
        """The ``(H, 7)`` chunk meant to start after ``committed (d, 7)`` has run: predicted from the robot
        state rolled forward through it (the scene as observed). Needs a VLASH checkpoint with ``d <= D``."""
        committed = np.asarray(committed, dtype=np.float32).reshape(-1, self.config.action_dim)
        if len(committed) > self.vlash_max_offset:
            raise ValueError(
                f"{type(self).__name__}: {len(committed)} committed actions, but the checkpoint was trained "
                f"with offsets of at most vlash_max_offset={self.vlash_max_offset}"
            )
        batch = self.batch(obs)
        ahead = roll_forward(np.asarray(obs.state, np.float32), committed)
        batch["robot"] = torch.from_numpy(self.batch.featurizer.robot(ahead))[None]
        return sample_flow(self._sampler(batch))

    def infer(self, obs: Observation) -> np.ndarray:
        return sample_flow(self.flow_sampler(obs))

    def infer_prefixed(
        self,
        obs: Observation,
        committed: np.ndarray,
        known: np.ndarray | None = None,
        ramp: int = 0,
        sampler: StateFlowSampler | None = None,
    ) -> np.ndarray:
        """The ``(H, 7)`` chunk that continues ``committed (d, 7)`` (raw actions meant for the chunk's
        first ``d`` steps); its first ``d`` rows are ``committed``. Needs a checkpoint trained for it
        (``d <= D``). With ``ramp`` r > 0 (Legato-style, ``r <= rtc_max_ramp``) the ``r`` action tokens after
        the prefix start from ``known (n, 7)`` (the previous chunk's actions for positions ``d ..``, raw; the
        ramp is cut to the tokens they cover) mixed with noise by the schedule of
        :mod:`wam.core.training_time_rtc`. ``sampler``: this observation's :meth:`flow_sampler`, when the
        caller already encoded it."""
        committed = np.asarray(committed, dtype=np.float32).reshape(-1, self.config.action_dim)
        d = len(committed)
        if d > self.trained_max_delay:
            raise ValueError(
                f"{type(self).__name__}: a committed prefix of {d} actions, but the checkpoint was trained "
                f"with prefixes of at most rtc_max_delay={self.trained_max_delay}"
            )
        if ramp > self.trained_max_ramp:
            raise ValueError(
                f"{type(self).__name__}: a ramp of {ramp} tokens, but the checkpoint was trained with ramps "
                f"of at most rtc_max_ramp={self.trained_max_ramp}"
            )
        sampler = self.flow_sampler(obs) if sampler is None else sampler
        if d == 0 and ramp == 0:
            return sample_flow(sampler)
        full = None
        if ramp:
            patch = self.config.action_patch
            known = np.asarray(known if known is not None else np.zeros((0, 7)), np.float32).reshape(-1, 7)
            known = known[: self.config.horizon - d]
            ramp = min(ramp, (d + len(known)) // patch - d // patch)  # the tokens the known actions cover
            need = (d // patch + ramp) * patch - d  # steps from d to the ramp's last token's end
            full = torch.zeros(self.config.horizon, self.config.action_dim)
            full[d : d + need] = sampler.normalize(known[:need])
        with torch.no_grad():
            x = continuation_euler(
                sampler.token_velocity, sampler.noise(), sampler.time_grid(), sampler.normalize(committed),
                self.config.action_patch, full, ramp,
            )
        chunk = sampler.unnormalize(x)
        chunk[:d] = np.clip(committed, -1.0, 1.0)  # exactly what runs, not its normalise round trip
        return chunk
