"""``WAMPolicy``: a trained world-action model as a :class:`wam.policy.Policy` for ``wam-eval``.

Per control step it puts the two views side by side (agentview left, wrist right, each resized to
``image_size`` if the renderer gave another size), normalises the 8-D state and unnormalises the action
chunk with the checkpoint's ``norm_stats.json`` through :mod:`data.normalize` (features
``observation.state`` and ``action``), and runs one :class:`~wam.models.sampling.ClosedLoopSession` step.

The unnormalised chunk is clipped to the controller's bounds ``action_bounds`` (LIBERO's OSC delta and
gripper commands live in [-1, 1]): a flow-matching sample may overshoot the q01..q99 range that the
normalisation maps to [-1, 1], and the environment would clip it anyway. Pass ``action_bounds=None``
to see the raw samples.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from data.features import ACTION as ACTION_KEY
from data.features import STATE as STATE_KEY
from data.normalize import FeatureStats, load_stats, normalize, unnormalize
from wam.checkpoint import NORM_STATS
from wam.models.model import WorldActionModel
from wam.models.sampling import ChunkSample, ClosedLoopSession
from wam.policy import Observation


class WAMPolicy:
    """Closed-loop policy over a :class:`WorldActionModel` (one chunk of ``action_horizon`` per query)."""

    cameras: tuple[str, ...] = ("agentview", "wrist")

    def __init__(
        self,
        model: WorldActionModel,
        stats: dict[str, FeatureStats],
        steps: int | None = None,
        seed: int = 0,
        use_cache: bool = True,
        action_bounds: tuple[float, float] | None = (-1.0, 1.0),
    ):
        for key in (STATE_KEY, ACTION_KEY):
            if key not in stats:
                raise KeyError(f"normalisation statistics lack {key!r}; have {sorted(stats)}")
        self.model = model.eval()
        self.state_stats, self.action_stats = stats[STATE_KEY], stats[ACTION_KEY]
        self.session = ClosedLoopSession(model, steps=steps, seed=seed, use_cache=use_cache)
        h, w = model.config.image_size
        self.image_size: tuple[int, int] = (h, w // 2)  # per camera; the runner renders at this size
        self.action_bounds = action_bounds
        self.last_sample: ChunkSample | None = None

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device | None = None,
        dtype: torch.dtype | None = None,
        steps: int | None = None,
        seed: int = 0,
        components_path: str | None = None,
        action_bounds: tuple[float, float] | None = (-1.0, 1.0),
    ) -> WAMPolicy:
        """Load ``model.safetensors`` + ``model_config.json`` + ``norm_stats.json`` from ``path``."""
        path = Path(path)
        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        model = WorldActionModel.from_pretrained(
            path, device=device, dtype=dtype, components_path=components_path
        )
        stats = load_stats(path / NORM_STATS)
        return cls(model, stats, steps=steps, seed=seed, action_bounds=action_bounds)

    def reset(self, task: str) -> None:
        self.session.reset(task)
        self.last_sample = None

    def new_session(self) -> WAMPolicy:
        """A second policy over the same model (weights shared, not copied) with its own episode state.

        A policy server gives each concurrent connection one (``wam-serve --slots N``), so N clients
        cost one model in memory. Episode state lives in the :class:`ClosedLoopSession`.
        """
        twin = copy.copy(self)
        s = self.session
        twin.session = ClosedLoopSession(
            self.model,
            steps=s.steps,
            shift=s.shift,
            seed=s.seed,
            use_cache=s.use_cache,
            with_video=s.with_video,
        )
        twin.session.condition = s.condition
        twin.last_sample = None
        return twin

    def side_by_side(self, images: dict[str, np.ndarray]) -> np.ndarray:
        """``(H, 2 W, 3) uint8``: agentview left, wrist right, each ``image_size``."""
        views = []
        for cam in self.cameras:
            if cam not in images:
                raise KeyError(f"Observation.images lacks {cam!r}; the policy needs {self.cameras}")
            img = np.asarray(images[cam])
            if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise ValueError(
                    f"Observation.images[{cam!r}] has shape {img.shape} dtype {img.dtype}; "
                    "expected (H, W, 3) uint8"
                )
            if img.shape[:2] != self.image_size:
                img = _resize(img, self.image_size)
            views.append(img)
        return np.concatenate(views, axis=1)

    def infer(self, obs: Observation) -> np.ndarray:
        """``(action_horizon, 7) float32`` unnormalised actions for ``obs``, within ``action_bounds``."""
        state = np.asarray(obs.state, dtype=np.float32)
        if state.shape != (self.model.config.state_dim,):
            raise ValueError(
                f"Observation.state has shape {state.shape}; expected ({self.model.config.state_dim},)"
            )
        frame = torch.from_numpy(self.side_by_side(obs.images)).permute(2, 0, 1).float() / 127.5 - 1.0
        state_n = torch.from_numpy(normalize(state, self.state_stats))
        self.last_sample = self.session.step(frame[None], state_n[None])
        actions = self.last_sample.actions[0].cpu().numpy()
        chunk = unnormalize(actions, self.action_stats).astype(np.float32)
        if self.action_bounds is not None:
            chunk = np.clip(chunk, *self.action_bounds)
        return chunk


def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
    y = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
    return y[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()
