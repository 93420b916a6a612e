"""Closed-loop inference: one action chunk (and the next video block) per control step.

Per control step t (:meth:`ClosedLoopSession.step`, or :meth:`ClosedLoopSession.sampler` for a caller
that integrates the flow itself, e.g. real-time chunking):

1. the observation is encoded once into its context latent, and (with the cross-step context cache, the
   default) run once through the backbone on its own: its per-layer keys/values join the session's
   context cache, where they stay while the frame is inside the window;
2. the block reads the context frames observed at steps ``t, t - H, .., t - (W - 1) H`` (``W`` =
   ``window``, H = ``action_horizon``; the run of those the policy was queried at, newest back, at most
   W, as the consecutive blocks of a training clip) by their cached keys/values; the other clean tokens
   (the state, and under self-feedback the fed-back block) run once against them;
3. ``steps`` Euler steps integrate the noisy video block and action chunk from tau = 0 (noise) to 1,
   each step running only the noisy tokens against the cached keys/values.

``context_cache=False`` keeps the raw frames instead and re-encodes and recomputes every window frame at
each query (same result; the cost the cache saves). ``use_cache=False`` also recomputes the clean prefix
at every Euler step. :meth:`ClosedLoopSession.reset` starts an episode: the context cache, the fed-back
block and the step counter are dropped (the action head's causal cache is reset at each episode
boundary, as in [WAM-AC]'s evaluation, Appendix C).

RoPE positions are absolute in the episode (:meth:`WAMConfig.context_position`), so a cached frame's
keys, rotated when it was observed, keep the same offset to every later block as in training.

Self-feedback: the generated block of one step is carried to the next as its one clean history block
(HIST), next to the fresh real observation; only the newest block is kept. On an episode's first step
there is no generated block yet: the observation repeated over one block's frames, encoded by the codec,
stands in ("nothing moves"). The fed-back block forecasts the H steps after the next query only when
the whole chunk runs between queries, so a self-feedback session refuses any other query step with a
:class:`PartialExecutionError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from wam.core import flow_matching as fm
from wam.core.flow_matching import euler_integrate
from wam.policies.world_action_model import backbone as bb
from wam.policies.world_action_model.model import Context, WorldActionModel

FEEDBACK_MODES = ("forecast", "still")  # what a self-feedback session feeds back (ClosedLoopSession)


class PartialExecutionError(RuntimeError):
    """A self-feedback model was queried other than once per whole executed chunk."""


@dataclass
class ChunkSample:
    """actions: ``(B, H, action_dim)`` normalised; video: ``(B, C, L, h, w)`` generated latents or None."""

    actions: torch.Tensor
    video: torch.Tensor | None


class BlockSampler:
    """The flow of one control step's action chunk, with the video block integrated alongside.

    :meth:`velocity` ``(B, H, D), tau -> (B, H, D)`` runs the denoiser on the actions ``x`` (it is
    differentiable in ``x``) and the session's video block at the same ``tau``. The video block moves
    forward by explicit Euler with the velocity of the latest call, so any increasing sequence of times
    works (several calls at one tau, as guidance makes, use the latest); :meth:`final_video` carries it
    to tau = 1. Plain Euler over :meth:`time_grid` (:func:`sample_block`) is what
    :meth:`ClosedLoopSession.step` runs.
    """

    def __init__(
        self,
        model: WorldActionModel,
        context: Context,
        steps: int,
        shift: float = 1.0,
        generator: torch.Generator | None = None,
        video_generator: torch.Generator | None = None,
    ):
        cfg = model.config
        self.model, self.context = model, context
        self.steps, self.shift = steps, shift
        self.batch = context.clean.shape[0]
        self.horizon, self.action_dim = cfg.action_horizon, cfg.action_dim
        self.generator = generator
        h, w = cfg.latent_size
        self._x_v: torch.Tensor | None = None
        if context.layout.has_video:
            shape = (self.batch, cfg.backbone.in_channels, context.layout.frames_per_block, h, w)
            self._x_v = fm.sample_noise(
                shape, video_generator or generator, model.device, model.compute_dtype
            )
        self._tau_v = 0.0
        self._v_v: torch.Tensor | None = None
        self._final: torch.Tensor | None = None
        self._noise: torch.Tensor | None = None

    def time_grid(self) -> torch.Tensor:
        """``(steps + 1,)`` increasing times from 0 to 1 (:func:`wam.core.flow_matching.time_grid`)."""
        return fm.time_grid(self.steps, self.shift)

    def noise(self) -> torch.Tensor:
        """``(B, H, D)`` initial action noise, drawn once from the session's action generator (every call
        returns a copy of the same draw)."""
        if self._noise is None:
            m, shape = self.model, (self.batch, self.horizon, self.action_dim)
            self._noise = fm.sample_noise(shape, self.generator, m.device, m.compute_dtype)
        return self._noise.clone()

    def velocity(self, x: torch.Tensor, tau: float, step_tau: torch.Tensor | None = None) -> torch.Tensor:
        """Action velocity ``(B, H, D)`` at ``x`` and time ``tau`` (differentiable in ``x``); ``step_tau``
        ``(B, H)``: one time per action step instead (training-time RTC's clean prefix at 1), the video
        block at ``tau``."""
        if x.shape != (self.batch, self.horizon, self.action_dim):
            raise ValueError(
                f"noisy actions have shape {tuple(x.shape)}; expected ({self.batch}, {self.horizon}, "
                f"{self.action_dim})"
            )
        tau = float(tau)
        if self._x_v is not None:
            self._advance_video(tau)
        t = torch.full((self.batch, 1), tau, device=self.model.device)
        t_a = t if step_tau is None else step_tau.to(self.model.device, torch.float32)[:, None]
        v_v, v_a = self.model.velocity(
            self.context,
            self._x_v,
            x[:, None].to(self.model.compute_dtype),
            t if self._x_v is not None else None,
            t_a,
        )
        if v_v is not None:
            self._v_v = v_v.detach()
        return v_a[:, 0]

    def _advance_video(self, tau: float) -> None:
        if self._final is not None:
            raise RuntimeError("BlockSampler: the video block was already carried to tau = 1")
        if tau < self._tau_v - 1e-9:
            raise ValueError(
                f"velocity at tau={tau} after tau={self._tau_v}: the video block only moves forward"
            )
        if tau > self._tau_v:
            if self._v_v is None:
                raise ValueError(
                    f"velocity at tau={tau} before any call at tau={self._tau_v}: start the integration at "
                    "the first time of time_grid()"
                )
            self._x_v = fm.euler_step(self._x_v, self._v_v.to(self._x_v.dtype), self._tau_v, tau)
            self._tau_v, self._v_v = tau, None

    def final_video(self) -> torch.Tensor | None:
        """The generated video block ``(B, C, L, h, w)`` at tau = 1 (None without video tokens)."""
        if self._x_v is None:
            return None
        if self._final is None:
            if self._tau_v < 1.0:
                self._advance_video(1.0)
            self._final = self._x_v.float()
        return self._final


def sample_block(sampler: BlockSampler) -> ChunkSample:
    """One block's action chunk by plain Euler (:func:`wam.core.flow_matching.euler_integrate`), with its
    video block."""
    x = euler_integrate(sampler)
    return ChunkSample(actions=x.float(), video=sampler.final_video())


@dataclass
class _Frame:
    """One observed context frame: its pixels (re-encoding mode) or its per-layer keys/values."""

    pixels: torch.Tensor | None  # (B, 3, H, W)
    kv: list[bb.KV] | None


class ClosedLoopSession:
    """Stateful per-episode inference over a :class:`WorldActionModel` (see the module docstring).

    ``use_cache=False`` recomputes the clean prefix at every denoising step; ``context_cache=False``
    re-encodes the window's frames at every query (same results, slower; kept for tests and
    benchmarks). ``seed`` makes the noise of an episode reproducible (reset re-seeds). ``condition``:
    an optional ``(1, D)`` embedding added to the state token at every step, the inference side of the
    model's ``extra_conditioner`` hook (e.g. the embedding of "advantage = positive").
    ``feedback`` (self-feedback only): ``"forecast"`` feeds the block generated at the previous query
    back ([WAM-AC]'s inference); ``"still"`` feeds the still block of the present observation at every
    query, so the fed-back forecast is never read (the ablation that says what the forecast adds).
    """

    def __init__(
        self,
        model: WorldActionModel,
        steps: int | None = None,
        shift: float | None = None,
        seed: int = 0,
        use_cache: bool = True,
        with_video: bool | None = None,
        context_cache: bool = True,
        feedback: str = "forecast",
    ):
        if feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback={feedback!r}: expected one of {FEEDBACK_MODES}")
        if context_cache and not use_cache:
            raise ValueError("context_cache=True needs use_cache=True (cached keys/values feed the prefix)")
        self.model = model
        self.steps = steps or model.config.inference_steps
        self.shift = shift if shift is not None else model.config.inference_shift
        self.seed, self.use_cache, self.with_video = seed, use_cache, with_video
        self.context_cache = context_cache
        self.feedback_mode = feedback
        self.task: str | None = None
        self.condition: torch.Tensor | None = None
        self._text: list | None = None  # per-layer text keys/values of the episode's instruction
        self._clear()

    def _clear(self) -> None:
        self.feedback: torch.Tensor | None = None
        self.frames: dict[int, _Frame] = {}  # control step -> context frame (the window's, at most)
        self.last_step: int | None = None
        self._pending: BlockSampler | None = None
        self.generator = torch.Generator().manual_seed(self.seed)
        self.video_generator = torch.Generator().manual_seed(self.seed + 1)

    def reset(self, task: str) -> None:
        """New episode: drop the context cache and the fed-back block, re-seed, encode the instruction."""
        self.task = task
        self._clear()
        self._text = self.model.text_keys_values(self.model.text_states([task]))

    def set_feedback(self, block: torch.Tensor | None) -> None:
        """Use ``block`` ``(B, C, L, h, w)`` as the next query's fed-back block (self-feedback)."""
        self.feedback, self._pending = block, None

    @torch.no_grad()
    def step(self, frame: torch.Tensor, state: torch.Tensor, step: int | None = None) -> ChunkSample:
        """One control step: the normalised action chunk for ``frame`` / ``state`` at control ``step``.

        frame: ``(B, 3, H, W)`` in [-1, 1] (views side by side); state: ``(B, state_dim)`` normalised;
        step: the control step of the episode (default: one chunk after the previous query, 0 first).
        """
        sampler = self.sampler(frame, state, step)
        out = sample_block(sampler)
        self._pending = None
        if self.model.config.self_feedback:
            self.feedback = out.video.to(self.model.compute_dtype)  # only the newest block is carried
        return out

    @torch.no_grad()
    def sampler(self, frame: torch.Tensor, state: torch.Tensor, step: int | None = None) -> BlockSampler:
        """Prepare control ``step`` (as :meth:`step`) and return its flow for the caller to integrate.

        The sampler's video block becomes the next step's fed-back block (self-feedback) when the next
        query starts.
        """
        model, cfg = self.model, self.model.config
        if self._text is None:
            raise RuntimeError("call reset(task) before step()")
        dev, dt = model.device, model.compute_dtype
        b = frame.shape[0]
        if frame.ndim != 4 or frame.shape[1] != 3 or tuple(frame.shape[2:]) != cfg.image_size:
            raise ValueError(
                f"frame has shape {tuple(frame.shape)}; expected (B, 3, {cfg.image_size[0]}, "
                f"{cfg.image_size[1]})"
            )
        if state.shape != (b, cfg.state_dim):
            raise ValueError(f"state has shape {tuple(state.shape)}; expected ({b}, {cfg.state_dim})")
        step = self._check_step(step)
        if self._pending is not None:  # the previous query's flow, integrated by the caller
            if cfg.self_feedback:
                self.feedback = self._pending.final_video().to(dt)
            self._pending = None
        frame = frame.to(dev, torch.float32)
        text = [(k.expand(b, -1, -1, -1), v.expand(b, -1, -1, -1)) for k, v in self._text]
        position = cfg.context_position(step)
        H = cfg.action_horizon
        self.frames = {s: f for s, f in self.frames.items() if s > step - cfg.window * H}
        if self.context_cache:  # encoded and run once, kept while inside the window
            ctx = model.encode_video(frame[:, :, None]).to(dt)
            self.frames[step] = _Frame(pixels=None, kv=model.context_keys_values(ctx, text, position))
        else:
            self.frames[step] = _Frame(pixels=frame, kv=None)
        window = [step]
        while len(window) < cfg.window and window[0] - H in self.frames:
            window.insert(0, window[0] - H)
        hist = None
        if cfg.self_feedback:
            if self.feedback is None or self.feedback_mode == "still":
                self.feedback = model.still_block(frame).to(dt)
            hist = self.feedback
        layout = model.token_layout("infer", self.with_video, n_ctx=len(window))
        offset = position - layout[0].frames_per_block * (len(window) - 1)
        cond = None if self.condition is None else self.condition.to(dev, dt).expand(b, -1)
        if self.context_cache:
            kvs = [self.frames[s].kv for s in window]
            ctx_kv = [
                (torch.cat([kv[i][0] for kv in kvs], 1), torch.cat([kv[i][1] for kv in kvs], 1))
                for i in range(len(kvs[0]))
            ]
            context = model.prepare_context(
                None,
                hist,
                state.to(dev, dt)[:, None],
                text,
                layout,
                cache=True,
                condition=cond,
                ctx_kv=ctx_kv,
                offset=offset,
            )
        else:
            pixels = torch.stack([self.frames[s].pixels for s in window], dim=1)  # (B, c, 3, H, W)
            latents = model.encode_video(pixels.flatten(0, 1)[:, :, None])[:, :, 0]  # re-encoded
            latents = latents.unflatten(0, (b, len(window))).transpose(1, 2).to(dt)  # (B, C, c, h, w)
            context = model.prepare_context(
                latents,
                hist,
                state.to(dev, dt)[:, None],
                text,
                layout,
                cache=self.use_cache,
                condition=cond,
                offset=offset,
            )
        self.last_step = step
        sampler = BlockSampler(model, context, self.steps, self.shift, self.generator, self.video_generator)
        self._pending = sampler
        return sampler

    def _check_step(self, step: int | None) -> int:
        H = self.model.config.action_horizon
        if step is None:
            return 0 if self.last_step is None else self.last_step + H
        step = int(step)
        if self.last_step is not None and step <= self.last_step:
            raise ValueError(f"control step {step} after step {self.last_step}: steps must increase")
        if self.model.config.self_feedback and self.last_step is not None and step != self.last_step + H:
            raise PartialExecutionError(
                f"self-feedback model queried at control step {step}, {step - self.last_step} steps after "
                f"the previous query at {self.last_step}; it needs the whole {H}-action chunk executed "
                "between queries (its fed-back block forecasts exactly those steps): execute every chunk "
                "whole (e.g. wam-eval --execution sync)"
            )
        return step
