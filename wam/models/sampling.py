"""Closed-loop inference: one action chunk (and the next video block) per control step.

Per control step (:meth:`ClosedLoopSession.step`): the current observation is encoded once into the
context latent; the clean prefix (context, the fed-back block under self-feedback, the state) runs
through the backbone once and its per-layer keys/values are cached (text keys/values are cached per
episode); then ``steps`` Euler steps integrate the noisy video block and action chunk from tau = 0
(noise) to 1, each step running only the noisy tokens against the cache.

Self-feedback: the generated block of one step is carried to the next as its one extra clean context
block (HIST_0), next to the fresh real observation; only the newest block is kept. On an episode's first
step there is no generated block yet: the observation repeated over one block's frames, encoded by the
codec, stands in ("nothing moves"). The feedback assumes the whole chunk is executed between queries.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from wam import flow_matching as fm
from wam.models.layout import TokenLayout
from wam.models.model import Context, WorldActionModel


@dataclass
class ChunkSample:
    """actions: ``(B, H, action_dim)`` normalised; video: ``(B, C, L, h, w)`` generated latents or None."""

    actions: torch.Tensor
    video: torch.Tensor | None


@torch.no_grad()
def sample_chunk(
    model: WorldActionModel,
    context: Context,
    steps: int,
    shift: float = 1.0,
    generator: torch.Generator | None = None,
    video_generator: torch.Generator | None = None,
) -> ChunkSample:
    """Euler-integrate one block from noise given a prepared (cached or uncached) ``context``.

    Action noise comes from ``generator``, video noise from ``video_generator`` (default: the same), so
    with two generators the actions see the same draws whether or not a video block is generated.
    """
    lay: TokenLayout = context.layout
    cfg, dev, dt = model.config, model.device, model.compute_dtype
    b = context.clean.shape[0]
    h, w = cfg.latent_size
    x_a = fm.sample_noise((b, 1, cfg.action_horizon, cfg.action_dim), generator, dev, dt)
    x_v = None
    if lay.has_video:
        shape = (b, cfg.backbone.in_channels, lay.frames_per_block, h, w)
        x_v = fm.sample_noise(shape, video_generator or generator, dev, dt)
    grid = fm.time_grid(steps, shift).tolist()
    for k in range(steps):
        tau = torch.full((b, 1), grid[k], device=dev)
        v_v, v_a = model.velocity(context, x_v, x_a, tau if x_v is not None else None, tau)
        x_a = fm.euler_step(x_a, v_a.to(dt), grid[k], grid[k + 1])
        if x_v is not None:
            x_v = fm.euler_step(x_v, v_v.to(dt), grid[k], grid[k + 1])
    return ChunkSample(actions=x_a[:, 0].float(), video=None if x_v is None else x_v.float())


class ClosedLoopSession:
    """Stateful per-episode inference over a :class:`WorldActionModel` (see the module docstring).

    ``use_cache=False`` recomputes the clean prefix at every denoising step (same result, slower; kept
    for tests and benchmarks). ``seed`` makes the noise of an episode reproducible (reset re-seeds).
    ``condition``: an optional ``(1, D)`` embedding added to the state token at every step, the inference
    side of the model's ``extra_conditioner`` hook (e.g. the embedding of "advantage = positive").
    """

    def __init__(
        self,
        model: WorldActionModel,
        steps: int | None = None,
        shift: float | None = None,
        seed: int = 0,
        use_cache: bool = True,
        with_video: bool | None = None,
    ):
        self.model = model
        self.steps = steps or model.config.inference_steps
        self.shift = shift if shift is not None else model.config.inference_shift
        self.seed, self.use_cache, self.with_video = seed, use_cache, with_video
        self.task: str | None = None
        self.feedback: torch.Tensor | None = None
        self.generator = torch.Generator().manual_seed(seed)
        self.video_generator = torch.Generator().manual_seed(seed + 1)
        self._text: list | None = None  # per-layer text keys/values of the episode's instruction
        self.condition: torch.Tensor | None = None

    def reset(self, task: str) -> None:
        """New episode: drop the fed-back block, re-seed the noise, encode (and cache) the instruction."""
        self.task = task
        self.feedback = None
        self.generator = torch.Generator().manual_seed(self.seed)
        self.video_generator = torch.Generator().manual_seed(self.seed + 1)
        self._text = self.model.text_keys_values(self.model.text_states([task]))

    @torch.no_grad()
    def step(self, frame: torch.Tensor, state: torch.Tensor) -> ChunkSample:
        """frame: ``(B, 3, H, W)`` in [-1, 1] (views side by side); state: ``(B, state_dim)`` normalised."""
        if self._text is None:
            raise RuntimeError("call reset(task) before step()")
        model, cfg = self.model, self.model.config
        dev, dt = model.device, model.compute_dtype
        b = frame.shape[0]
        if frame.ndim != 4 or frame.shape[1] != 3 or tuple(frame.shape[2:]) != cfg.image_size:
            raise ValueError(
                f"frame has shape {tuple(frame.shape)}; expected (B, 3, {cfg.image_size[0]}, "
                f"{cfg.image_size[1]})"
            )
        if state.shape != (b, cfg.state_dim):
            raise ValueError(f"state has shape {tuple(state.shape)}; expected ({b}, {cfg.state_dim})")
        frame = frame.to(dev, torch.float32)
        ctx = model.encode_video(frame[:, :, None]).to(dt)  # once per control step
        hist = None
        if cfg.self_feedback:
            if self.feedback is None:
                still = frame[:, :, None].expand(-1, -1, 1 + cfg.frames_per_block, -1, -1)
                self.feedback = model.encode_video(still)[:, :, 1:].to(dt)
            hist = self.feedback
        layout = model.token_layout("infer", self.with_video)
        text = [(k.expand(b, -1, -1, -1), v.expand(b, -1, -1, -1)) for k, v in self._text]
        cond = None if self.condition is None else self.condition.to(dev, dt).expand(b, -1)
        context = model.prepare_context(
            ctx, hist, state.to(dev, dt)[:, None], text, layout, cache=self.use_cache, condition=cond
        )
        out = sample_chunk(model, context, self.steps, self.shift, self.generator, self.video_generator)
        if cfg.self_feedback:
            self.feedback = out.video.to(dt)  # only the newest generated block is carried
        return out
