"""``WAMPolicy``: a trained world-action model as a :class:`wam.core.policy_interface.Policy` for
``wam-eval``.

Per control step it puts the two views side by side (agentview left, wrist right, each resized to
``image_size`` if the renderer gave another size), normalises the 8-D state and unnormalises the action
chunk with the checkpoint's ``norm_stats.json`` through :mod:`data.normalize` (features
``observation.state`` and ``action``), and runs one :class:`~.sampling.ClosedLoopSession` step
at the observation's control step (``Observation.step``): the session keeps the context frames of the
window across queries and drops them at ``reset``.

It is a :class:`wam.core.policy_interface.FlowPolicy`: :meth:`WAMPolicy.flow_sampler` exposes the velocity of
the
action tokens (the video block of the conditioning variants is integrated alongside), so real-time
chunking can guide it; ``infer(obs)`` equals ``sample_flow(flow_sampler(obs))``.

Self-feedback policies set ``requires_whole_chunks = True``: their fed-back block forecasts the H steps
after the next query, so execution policies must run every chunk whole (the runner's validation can
refuse others before an episode starts); a query at any other step raises
:class:`~.sampling.PartialExecutionError`.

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
from wam.core.checkpoint_folder import MODEL_CONFIG, NORM_STATS, RECIPE
from wam.core.policy_interface import Observation
from wam.core.training_time_rtc import continuation_euler
from wam.policies.world_action_model.model import WorldActionModel
from wam.policies.world_action_model.sampling import BlockSampler, ChunkSample, ClosedLoopSession


class WAMPolicy:
    """Closed-loop policy over a :class:`WorldActionModel` (one chunk of ``horizon`` actions per query)."""

    cameras: tuple[str, ...] = ("agentview", "wrist")

    def __init__(
        self,
        model: WorldActionModel,
        stats: dict[str, FeatureStats],
        steps: int | None = None,
        seed: int = 0,
        use_cache: bool = True,
        action_bounds: tuple[float, float] | None = (-1.0, 1.0),
        context_cache: bool = True,
        feedback: str = "forecast",
    ):
        for key in (STATE_KEY, ACTION_KEY):
            if key not in stats:
                raise KeyError(f"normalisation statistics lack {key!r}; have {sorted(stats)}")
        self.model = model.eval()
        cfg = model.config
        self.state_stats, self.action_stats = stats[STATE_KEY], stats[ACTION_KEY]
        self.session = ClosedLoopSession(
            model,
            steps=steps,
            seed=seed,
            use_cache=use_cache,
            context_cache=context_cache and use_cache,
            feedback=feedback,
        )
        h, w = cfg.image_size
        self.image_size: tuple[int, int] = (h, w // 2)  # per camera; the runner renders at this size
        self.horizon: int = cfg.action_horizon
        self.requires_whole_chunks: bool = cfg.self_feedback
        self.trained_max_delay: int = cfg.rtc_max_delay  # D of training-time RTC (0: not trained for it)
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
        window: int | None = None,
        feedback: str = "forecast",
    ) -> WAMPolicy:
        """Load ``model.safetensors`` + ``model_config.json`` + ``norm_stats.json`` from ``path``.

        The window the model was trained with is the one it runs with: a ``window`` argument or the
        checkpoint's recipe (``config.json``, ``model.window``) disagreeing with ``model_config.json``
        is an error before anything runs. ``feedback="still"`` (self-feedback only) feeds the still block
        back at every query, so the forecast is never read: ``wam-eval --policy 'CKPT?feedback=still'``.
        """
        path = Path(path)
        check_checkpoint_window(path, window)
        if feedback != "forecast" and not WorldActionModel.read_config(path).self_feedback:
            raise ValueError(
                f"{path / MODEL_CONFIG}: feedback={feedback!r} needs a self-feedback model (self_feedback is "
                "false: this model feeds no block back)"
            )
        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        model = WorldActionModel.from_pretrained(
            path, device=device, dtype=dtype, components_path=components_path
        )
        stats = load_stats(path / NORM_STATS)
        return cls(model, stats, steps=steps, seed=seed, action_bounds=action_bounds, feedback=feedback)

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
            context_cache=s.context_cache,
            feedback=s.feedback_mode,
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

    def _inputs(self, obs: Observation) -> tuple[torch.Tensor, torch.Tensor]:
        """``(1, 3, H, W)`` frame in [-1, 1] and ``(1, 8)`` normalised state of ``obs``."""
        state = np.asarray(obs.state, dtype=np.float32)
        if state.shape != (self.model.config.state_dim,):
            raise ValueError(
                f"Observation.state has shape {state.shape}; expected ({self.model.config.state_dim},)"
            )
        frame = torch.from_numpy(self.side_by_side(obs.images)).permute(2, 0, 1).float() / 127.5 - 1.0
        return frame[None], torch.from_numpy(normalize(state, self.state_stats))[None]

    def infer(self, obs: Observation) -> np.ndarray:
        """``(horizon, 7) float32`` unnormalised actions for ``obs``, within ``action_bounds``."""
        frame, state = self._inputs(obs)
        self.last_sample = self.session.step(frame, state, obs.step)
        return self.unnormalize(self.last_sample.actions[0])

    def infer_prefixed(self, obs: Observation, committed: np.ndarray) -> np.ndarray:
        """The ``(horizon, 7)`` chunk that continues ``committed (d, 7)`` (raw actions meant for its first
        ``d`` steps; its first ``d`` rows are them): sampled with them hard-inpainted at flow time 1, as the
        checkpoint was trained (``rtc_max_delay`` D >= d; :mod:`wam.core.training_time_rtc`)."""
        committed = np.asarray(committed, dtype=np.float32).reshape(-1, self.model.config.action_dim)
        d = len(committed)
        if d > self.trained_max_delay:
            raise ValueError(
                f"WAMPolicy: a committed prefix of {d} actions, but the checkpoint was trained with prefixes "
                f"of at most rtc_max_delay={self.trained_max_delay}"
            )
        sampler = self.flow_sampler(obs)
        with torch.no_grad():
            x = continuation_euler(
                sampler.token_velocity, sampler.noise(), sampler.time_grid(), sampler.normalize(committed), 1
            )
        self.last_sample = ChunkSample(actions=x[None].float(), video=sampler.block.final_video())
        chunk = self.unnormalize(x)
        chunk[:d] = committed if self.action_bounds is None else np.clip(committed, *self.action_bounds)
        return chunk

    def flow_sampler(self, obs: Observation) -> WAMFlowSampler:
        """Prepare the query at ``obs`` (context cache, fed-back block) and return its action flow."""
        frame, state = self._inputs(obs)
        self.last_sample = None
        return WAMFlowSampler(self, self.session.sampler(frame, state, obs.step))

    def normalize(self, actions: np.ndarray) -> torch.Tensor:
        """``(n, 7)`` unnormalised actions -> ``(n, 7)`` float32 in the model's space."""
        return torch.from_numpy(normalize(np.asarray(actions, dtype=np.float32), self.action_stats)).float()

    def unnormalize(self, x: torch.Tensor) -> np.ndarray:
        """``(H, 7)`` normalised actions -> ``(H, 7) float32`` within ``action_bounds``."""
        chunk = unnormalize(x.detach().float().cpu().numpy(), self.action_stats).astype(np.float32)
        if self.action_bounds is not None:
            chunk = np.clip(chunk, *self.action_bounds)
        return chunk


class WAMFlowSampler:
    """:class:`wam.core.policy_interface.FlowSampler` of one :class:`WAMPolicy` query (batch 1, ``(H, 7)``
    tensors)."""

    def __init__(self, policy: WAMPolicy, block: BlockSampler):
        if block.batch != 1:
            raise ValueError(f"a policy query has batch 1, got {block.batch}")
        self.policy, self.block = policy, block
        self.horizon, self.action_dim, self.steps = block.horizon, block.action_dim, block.steps

    def noise(self) -> torch.Tensor:
        return self.block.noise()[0]

    def velocity(self, x: torch.Tensor, tau: float) -> torch.Tensor:
        return self.block.velocity(x[None], tau)[0]

    def token_velocity(self, x: torch.Tensor, step_tau: torch.Tensor) -> torch.Tensor:
        """``v`` for ``x (H, 7)`` with one time per action step ``step_tau (H,)``; the video block moves at
        the sampler's global time, the smallest of them (the steps outside the committed prefix)."""
        return self.block.velocity(x[None], float(step_tau.min()), step_tau[None])[0]

    def time_grid(self) -> torch.Tensor:
        return self.block.time_grid()

    def normalize(self, actions: np.ndarray) -> torch.Tensor:
        return self.policy.normalize(actions)

    def unnormalize(self, x: torch.Tensor) -> np.ndarray:
        return self.policy.unnormalize(x)


def check_checkpoint_window(path: str | Path, window: int | None = None) -> int:
    """The window of checkpoint ``path`` (``model_config.json``); raises if ``window`` (when given) or
    the checkpoint's recipe ``config.json`` (when present) names another one."""
    path = Path(path)
    got = WorldActionModel.read_config(path).window
    if window is not None and int(window) != got:
        raise ValueError(
            f"{path / MODEL_CONFIG}: the model was trained with window={got}, but window={window} was "
            "asked for; a block must read the same context frames at inference as in training"
        )
    recipe = path / RECIPE
    if recipe.is_file():
        import json

        model = json.loads(recipe.read_text()).get("model", {})
        if isinstance(model, dict) and "window" in model and model["window"] != got:
            raise ValueError(
                f"{recipe}: model.window={model['window']} differs from {path / MODEL_CONFIG}'s "
                f"window={got}; the checkpoint's recipe and model disagree"
            )
    return got


def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
    y = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
    return y[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()
