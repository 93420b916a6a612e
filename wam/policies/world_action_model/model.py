"""``WorldActionModel``: one shared Wan2.2 DiT that denoises video latents and action chunks ([WAM-AC]).

Tokens (:mod:`~.token_layout`): one clean context frame per block (the observation at the block's
start, encoded on its own), under self-feedback one clean history block per block, one state token
per block, and the noisy video and action tokens of each block; text enters through every block's
cross-attention. Every block reads the ``window`` most recent context frames (the present). Who sees
whom is data (:mod:`~.masks`); the variants differ only in the config switches (:mod:`~.config`). Flow
matching follows :mod:`wam.core.flow_matching` ([WAM-AC] Eq. 1: tau = 0 noise, 1 data; clean tokens at
tau = 1; [Wan2.2] timestep = (1 - tau) * 1000).

Training: ``model(batch)`` / ``model.compute_loss(batch)`` -> ``{"loss", "loss_action", "loss_video"}``
with ``loss = loss_action + align * loss_video`` ([WAM-AC] Eq. 3, λ = ``align``; ``loss_video`` detached
when ``align == 0``; a zero tensor for the action-only variant, which has no video tokens). Under DDP /
DeepSpeed call the wrapped module (``forward``), not ``compute_loss`` directly. Inference: :mod:`~.sampling`.

Times: per sample and per block, video ``tau_v`` and action ``tau_a`` are drawn independently
(``shared_time=False``) or ``tau_a = tau_v`` (``shared_time=True``), uniformly or with Wan's shift ([Wan2.2]).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from diffusers import WanTransformer3DModel
from torch import nn

from wam.core import flow_matching as fm
from wam.core.pretrained import PretrainedModel
from wam.core.training_time_rtc import prefix_mask, sample_delays
from wam.policies.advantage_conditioning import advantage_weights
from wam.policies.world_action_model import backbone as bb
from wam.policies.world_action_model.batch import (
    check_batch,
    context_frame_index,
    context_frames,
    latent_mask_from_video_mask,
    split_clip,
)
from wam.policies.world_action_model.components import FrozenComponents, check_component_configs
from wam.policies.world_action_model.config import MODEL_TYPE, WAMConfig, WanBackboneConfig
from wam.policies.world_action_model.heads import ActionDecoder, ActionEncoder, StateEncoder
from wam.policies.world_action_model.masks import (
    MaskRules,
    attention_mask,
    key_validity,
    mask_padded_keys,
    prefix_is_closed,
)
from wam.policies.world_action_model.token_layout import TokenLayout, inference_layout, training_layout

log = logging.getLogger(__name__)


@dataclass
class LoadReport:
    """What loading pretrained backbone weights did (also logged)."""

    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    mismatched: list[str] = field(default_factory=list)
    initialised: list[str] = field(default_factory=list)  # new (non-Wan) parameters, freshly initialised


@dataclass
class Context:
    """Everything a denoising step needs besides the noisy tokens (built by ``prepare_context``).

    With ``prefix_kv`` set, the clean tokens' per-layer keys/values are reused (cached inference);
    otherwise the clean tokens are run again with the noisy ones (training, uncached inference).
    """

    layout: TokenLayout
    mask: torch.Tensor  # (S, S) bool, or (B, S, S) with padded keys removed (training)
    rope: bb.Rope  # (1, S, 1, head_dim / 2)
    text_kv: list[bb.KV]
    clean: torch.Tensor  # (B, n_clean, D); without the CTX tokens when their KV came precomputed
    prefix_kv: list[bb.KV] | None = None


class WorldActionModel(PretrainedModel, nn.Module):
    """Shared-DiT world-action model (see the module docstring). ``config``: :class:`WAMConfig`."""

    model_type = MODEL_TYPE
    config_class = WAMConfig
    #: checkpoints written before config_version 1 predate self-feedback's training options, before 2
    #: training-time RTC, before 3 the advantage loss weight
    config_version = 3
    legacy_defaults = {
        "feedback_dropout": 0.0,
        "feedback_noise": 0.0,
        "rtc_max_delay": 0,
        "rtc_delay_decay": 0.0,
        "advantage_weight_negative": 1.0,
    }

    def __init__(self, config: WAMConfig, backbone: WanTransformer3DModel | None = None):
        super().__init__()
        self.config = config
        if backbone is None:
            backbone = WanTransformer3DModel(**config.backbone.to_diffusers())
        got = WanBackboneConfig.from_diffusers(backbone.config, where="backbone")
        if got != config.backbone:
            raise ValueError(f"backbone config {got} does not match the model config's {config.backbone}")
        self.backbone = backbone
        dim = config.backbone.inner_dim
        self.state_encoder = StateEncoder(config.state_dim, dim)
        self.action_encoder = ActionEncoder(
            config.action_dim, config.action_horizon, dim, time_dim=config.backbone.freq_dim
        )
        self.action_decoder = ActionDecoder(dim, config.action_dim, config.action_horizon)
        # Hook for extra per-sample conditioning (e.g. a stage-advantage indicator): a module mapping the
        # batch to a (B, D) embedding added to every state token. None: no extra conditioning. With
        # config.advantage_condition it is the advantage indicator's embedding (saved with the weights).
        self.extra_conditioner: nn.Module | None = None
        if config.advantage_condition:
            from wam.policies.advantage_conditioning import AdvantageConditioner

            self.extra_conditioner = AdvantageConditioner(
                dim, config.advantage_dropout, config.advantage_deploy
            )
        self.gradient_checkpointing = False
        self.frozen = FrozenComponents(config)
        self._memo: dict[tuple, Any] = {}
        self._freeze_unused()

    # ------------------------------------------------------------------ construction
    def _freeze_unused(self) -> None:
        """The video head gets no gradient when the video loss is off: freeze it (DDP needs no
        ``find_unused_parameters``; every trainable parameter receives a gradient in every variant)."""
        self.backbone.proj_out.requires_grad_(self.config.align > 0)

    @classmethod
    def from_wan_config(cls, wan_config: dict[str, Any], **overrides: Any) -> WorldActionModel:
        """A fresh model whose backbone is ``WanTransformer3DModel(**wan_config)``; works under
        ``torch.device("meta")`` (e.g. to count the 5B parameters without allocating them)."""
        backbone = WanBackboneConfig.from_diffusers(wan_config)
        return cls(WAMConfig(backbone=backbone, **overrides))

    @classmethod
    def from_wan_pretrained(
        cls,
        folder: str | Path,
        subfolder: str | None = "transformer",
        dtype: torch.dtype = torch.float32,
        **overrides: Any,
    ) -> tuple[WorldActionModel, LoadReport]:
        """Backbone weights from a local diffusers Wan folder; new modules initialised fresh.

        ``overrides`` are :class:`WAMConfig` fields; ``components_path`` defaults to ``folder`` (its
        ``vae/``, ``text_encoder/``, ``tokenizer/`` are loaded on first use and checked now).
        """
        folder = Path(folder)
        where = folder / subfolder if subfolder else folder
        if not (where / "config.json").is_file():
            raise FileNotFoundError(f"no diffusers Wan transformer config at {where / 'config.json'}")
        wan, info = WanTransformer3DModel.from_pretrained(
            folder, subfolder=subfolder, torch_dtype=dtype, output_loading_info=True
        )
        overrides.setdefault("components_path", str(folder))
        cfg = WAMConfig(backbone=WanBackboneConfig.from_diffusers(wan.config, where=str(where)), **overrides)
        check_component_configs(cfg)
        model = cls(cfg, backbone=wan)
        report = LoadReport(
            missing=list(info.get("missing_keys", [])),
            unexpected=list(info.get("unexpected_keys", [])),
            mismatched=[str(m) for m in info.get("mismatched_keys", [])],
            initialised=[n for n, _ in model.named_parameters() if not n.startswith("backbone.")],
        )
        log.info(
            "backbone from %s: %d missing, %d unexpected keys; %d new parameters initialised",
            where,
            len(report.missing),
            len(report.unexpected),
            len(report.initialised),
        )
        for module in (model.state_encoder, model.action_encoder, model.action_decoder):
            module.to(dtype)  # the backbone keeps diffusers' fp32 modules (_keep_in_fp32_modules)
        return model, report

    def load_backbone_state_dict(
        self, state_dict: dict[str, torch.Tensor], strict: bool = False
    ) -> LoadReport:
        """Load a diffusers ``WanTransformer3DModel`` state dict (keys without ``backbone.``)."""
        meta = any(p.is_meta for p in self.backbone.parameters())
        res = self.backbone.load_state_dict(state_dict, strict=strict, assign=meta)
        self._freeze_unused()
        return LoadReport(missing=list(res.missing_keys), unexpected=list(res.unexpected_keys))

    # ------------------------------------------------------------------ trainer-facing API
    @property
    def device(self) -> torch.device:
        return self.backbone.patch_embedding.weight.device

    @property
    def compute_dtype(self) -> torch.dtype:
        return self.backbone.patch_embedding.weight.dtype

    def gradient_checkpointing_enable(self) -> None:
        """Recompute each Wan block in the backward pass (activation memory ~ one block)."""
        self.gradient_checkpointing = True

    def gradient_checkpointing_disable(self) -> None:
        self.gradient_checkpointing = False

    def frozen_modules(self) -> dict[str, nn.Module]:
        """The frozen components (codec, text encoder): outside ``parameters()`` and ``state_dict()``."""
        return self.frozen.modules()

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def forward(
        self, batch: dict[str, Any], generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        return self.compute_loss(batch, generator=generator)

    # ------------------------------------------------------------------ frozen encoders
    def encode_video(self, video: torch.Tensor) -> torch.Tensor:
        """``(B, 3, 1 + 4k, H, W)`` in [-1, 1] -> latents ``(B, C, 1 + k, h, w)`` (frozen codec)."""
        return self.frozen.codec(video.device).encode(video)

    def encode_context(self, video: torch.Tensor) -> torch.Tensor:
        """Clip ``(B, 3, T, H, W)`` -> ``(B, C, n, h, w)``: each block's context frame encoded on its own."""
        frames = context_frames(video, self.config)  # (B, n, 3, 1, H, W)
        b, n = frames.shape[:2]
        z = self.encode_video(frames.flatten(0, 1))  # (B n, C, 1, h, w)
        return z[:, :, 0].unflatten(0, (b, n)).transpose(1, 2)

    def text_states(self, tasks: list[str], device: torch.device | None = None) -> torch.Tensor:
        """Instructions -> ``(B, text_len, text_dim)`` frozen encoder states (cached per instruction)."""
        return self.frozen.text()(list(tasks), device or self.device, self.compute_dtype)

    # ------------------------------------------------------------------ training
    def compute_loss(
        self,
        batch: dict[str, Any],
        generator: torch.Generator | None = None,
        time_sampling: str | None = None,
    ) -> dict[str, torch.Tensor]:
        """Flow-matching losses of one batch (format: :mod:`~.batch`).

        ``time_sampling`` overrides the config's distribution of the flow times (``"uniform"`` /
        ``"shifted"``), so that checkpoints trained under different ones are scored under one."""
        cfg, dev, dt = self.config, self.device, self.compute_dtype
        sampling = cfg.time_sampling if time_sampling is None else time_sampling  # checked by fm.sample_time
        b = check_batch(batch, cfg, dev)
        ctx, ctx_mask, latents, latent_mask = self._batch_latents(batch)
        hist = target = target_mask = None
        if cfg.has_video:
            hist, target, target_mask = split_clip(latents.to(dt), latent_mask, cfg)
        if hist is not None and self.training and (cfg.feedback_dropout or cfg.feedback_noise):
            hist = self._augment_feedback(hist, batch, generator)
        n = cfg.n_blocks
        tau_v = tau_a = None
        if cfg.has_video:
            tau_v = fm.sample_time((b, n), sampling, cfg.time_shift, generator, dev)
        if cfg.shared_time and tau_v is not None:
            tau_a = tau_v
        else:
            tau_a = fm.sample_time((b, n), sampling, cfg.time_shift, generator, dev)
        actions = batch["actions"].to(dt)
        noise_v = fm.sample_noise(tuple(target.shape), generator, dev, dt) if cfg.has_video else None
        noise_a = fm.sample_noise(tuple(actions.shape), generator, dev, dt)

        layout = self.token_layout("train")
        text = batch.get("text")
        context = self.prepare_context(
            ctx.to(dt),
            hist,
            batch["state"].to(dt),
            self.text_states(batch["task"]) if text is None else text,
            layout,
            cache=False,
            condition=self._extra_condition(batch),
        )
        valid = key_validity(layout[0], ctx_mask, latent_mask, target_mask, batch["action_mask"])
        if not bool(valid.all()):  # padded frames / steps: no real token may attend them
            context.mask = mask_padded_keys(context.mask, valid)
        x_a = fm.interpolate(noise_a, actions, tau_a)
        m = batch["action_mask"].to(dev)[..., None].float()
        if cfg.rtc_max_delay:  # the first block's committed prefix: clean, tau = 1, out of the loss
            delays = sample_delays(b, cfg.rtc_max_delay, cfg.rtc_delay_decay, generator).to(dev)
            first = torch.zeros(b, n, cfg.action_horizon, dtype=torch.bool, device=dev)
            first[:, 0] = prefix_mask(delays, cfg.action_horizon)
            x_a = torch.where(first[..., None], actions, x_a)
            tau_a = torch.where(first, torch.ones_like(first, dtype=tau_a.dtype), tau_a[..., None])
            m = m * (~first)[..., None].float()
        x_v = None
        if cfg.has_video:
            x_v = _per_frame_interpolate(noise_v, target, tau_v, cfg.latent_frames_per_block)
        v_v, v_a = self.velocity(context, x_v, x_a, tau_v, tau_a)

        if cfg.advantage_weight_negative != 1.0:  # [Chi0]'s indicator as a loss weight, block by block
            m = m * advantage_weights(batch, cfg.advantage_weight_negative, (b, n)).to(dev)[..., None, None]
        err_a = (v_a.float() - fm.velocity_target(noise_a, actions).float()).pow(2)
        loss_action = (err_a * m).sum() / (m.sum() * cfg.action_dim).clamp(min=1.0)
        if cfg.has_video:
            err_v = (v_v.float() - fm.velocity_target(noise_v, target).float()).pow(2).mean(dim=(1, 3, 4))
            mv = target_mask.float()
            loss_video = (err_v * mv).sum() / mv.sum().clamp(min=1.0)
        else:
            loss_video = loss_action.new_zeros(())
        if cfg.align > 0:
            loss = loss_action + cfg.align * loss_video
        else:
            loss, loss_video = loss_action, loss_video.detach()
        return {"loss": loss, "loss_action": loss_action, "loss_video": loss_video}

    def still_block(self, frames: torch.Tensor) -> torch.Tensor:
        """Observations ``(B, 3, H, W)`` in [-1, 1] -> ``(B, C, L, h, w)``: each repeated over one block's
        frames and encoded, the fed-back block's stand-in when no forecast exists ("nothing moves")."""
        still = frames[:, :, None].expand(-1, -1, 1 + self.config.frames_per_block, -1, -1)
        return self.encode_video(still)[:, :, 1:]

    def _augment_feedback(
        self, hist: torch.Tensor, batch: dict[str, Any], generator: torch.Generator | None
    ) -> torch.Tensor:
        """Self-feedback training: HIST ``(B, C, n L, h, w)`` with ``feedback_dropout`` of its blocks
        replaced by their still block and the rest noised by ``s ~ U[0, feedback_noise]``
        (:class:`~.config.WAMConfig`). Drawn on ``generator``'s device, as the flow times."""
        cfg = self.config
        if cfg.feedback_dropout and batch.get("video") is None:
            raise ValueError(
                f"feedback_dropout={cfg.feedback_dropout} needs the batch's 'video': the still block "
                "is the codec's encoding of a context frame repeated, and a pre-encoded batch "
                "(context_latents + latents) holds no pixels"
            )
        b, n, L = hist.shape[0], cfg.n_blocks, cfg.latent_frames_per_block
        gen_device = generator.device if generator is not None else "cpu"
        drop = torch.zeros(b, n, dtype=torch.bool)
        if cfg.feedback_dropout:
            drop = torch.rand((b, n), generator=generator, device=gen_device) < cfg.feedback_dropout
        drop = drop.to(hist.device)
        if cfg.feedback_noise:
            s = torch.rand((b, n), generator=generator, device=gen_device) * cfg.feedback_noise
            eps = fm.sample_noise(tuple(hist.shape), generator, hist.device, hist.dtype)
            noised = _per_frame_interpolate(eps, hist, 1.0 - s.to(hist.device), L)
            keep = drop.repeat_interleave(L, dim=1)[:, None, :, None, None]
            hist = torch.where(keep, hist, noised)
        if bool(drop.any()):
            video = batch["video"].float().to(hist.device)
            frames = context_frames(video, cfg)[:, :, :, 0]  # (B, n, 3, H, W)
            idx_b, idx_n = drop.nonzero(as_tuple=True)
            still = self.still_block(frames[idx_b, idx_n]).to(hist.dtype)  # (k, C, L, h, w)
            blocks = hist.unflatten(2, (n, L)).clone()  # (B, C, n, L, h, w)
            blocks[idx_b, :, idx_n] = still
            hist = blocks.flatten(2, 3)
        return hist

    def _batch_latents(
        self, batch: dict[str, Any]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Context latents ``(B, C, n, h, w)`` with their ``(B, n)`` validity, and (variants with video)
        the clip's latents ``(B, C, F, h, w)`` with ``(B, F)`` validity; encodes the video if needed."""
        cfg = self.config

        def ones(x: torch.Tensor, dim: int) -> torch.Tensor:
            return torch.ones(x.shape[0], x.shape[dim], dtype=torch.bool, device=x.device)

        if batch.get("context_latents") is not None:
            ctx = batch["context_latents"]
            cmask = batch.get("context_mask")
            lat = batch.get("latents") if cfg.has_video else None
            lmask = batch.get("latent_mask") if lat is not None else None
            return (
                ctx,
                ones(ctx, 2) if cmask is None else cmask,
                lat,
                ones(lat, 2) if lat is not None and lmask is None else lmask,
            )
        video = batch["video"].float()
        vmask = batch.get("video_mask")
        ctx = self.encode_context(video)
        cmask = ones(ctx, 2) if vmask is None else vmask[:, context_frame_index(cfg)]
        if not cfg.has_video:  # action-only reads the context frames only
            return ctx, cmask, None, None
        lat = self.encode_video(video)
        lmask = ones(lat, 2) if vmask is None else latent_mask_from_video_mask(vmask)
        return ctx, cmask, lat, lmask

    def _extra_condition(self, batch: dict[str, Any]) -> torch.Tensor | None:
        return None if self.extra_conditioner is None else self.extra_conditioner(batch)

    # ------------------------------------------------------------------ the denoiser
    def token_layout(
        self, which: str, with_video: bool | None = None, n_ctx: int = 1
    ) -> tuple[TokenLayout, torch.Tensor]:
        """Memoised (layout, mask) for ``"train"`` or ``"infer"`` (one block over ``n_ctx`` frames)."""
        key = ("layout", which, with_video, n_ctx if which == "infer" else None)
        if key not in self._memo:
            layout = (
                training_layout(self.config)
                if which == "train"
                else inference_layout(self.config, n_ctx, with_video)
            )
            mask = attention_mask(layout, MaskRules.from_config(self.config))
            if not prefix_is_closed(mask, layout.n_clean):
                raise AssertionError("mask lets a clean token attend to a noisy one")
            self._memo[key] = (layout, mask)
        return self._memo[key]

    def _device_mask(self, mask: torch.Tensor) -> torch.Tensor:
        key = ("mask", id(mask), self.device)
        if key not in self._memo:
            self._memo[key] = mask.to(self.device)
        return self._memo[key]

    def _rope(self, layout: TokenLayout, offset: int = 0) -> bb.Rope:
        """RoPE of ``layout`` with every temporal position moved by ``offset`` frames (memoised)."""
        key = ("rope", id(layout), offset, self.device)
        if key not in self._memo:
            shifted = layout.shifted(offset) if offset else layout
            self._memo[key] = bb.rope_for_positions(self.backbone, shifted.frame, shifted.row, shifted.col)
        return self._memo[key]

    def context_keys_values(
        self, ctx: torch.Tensor, text: torch.Tensor | list[bb.KV], position: int
    ) -> list[bb.KV]:
        """Per-layer keys/values of one context frame ``(B, C, 1, h, w)`` at RoPE frame ``position``.

        A context frame attends only to itself, so these are exactly its keys/values inside any
        sequence that holds it (training clip or control step): computed once when the frame is
        observed and kept across control steps (:class:`~.sampling.ClosedLoopSession`).
        """
        _check_latents("context latents", ctx, self.config, 1)
        wan = self.backbone
        x = bb.patchify(wan, ctx.to(self.compute_dtype))
        lay, _ = self.token_layout("infer", n_ctx=1)
        rope = _rope_slice(self._rope(lay, position), 0, lay.tokens_per_frame)  # CTX_0 comes first
        text_kv = text if isinstance(text, list) else self.text_keys_values(text)
        _, temb6 = bb.time_embedding(wan, torch.zeros(x.shape[:2], device=x.device), x.dtype)
        _, kv = bb.run_blocks(wan, x, temb6, rope, None, text_kv)
        return kv

    def prepare_context(
        self,
        ctx: torch.Tensor | None,
        hist: torch.Tensor | None,
        state: torch.Tensor,
        text: torch.Tensor | list[bb.KV],
        layout: tuple[TokenLayout, torch.Tensor],
        cache: bool,
        condition: torch.Tensor | None = None,
        ctx_kv: list[bb.KV] | None = None,
        offset: int = 0,
    ) -> Context:
        """Embed the clean tokens; with ``cache`` also run them once and keep their keys/values.

        ctx: ``(B, C, n_ctx, h, w)`` context latents, or None when ``ctx_kv`` gives their per-layer
        keys/values (from :meth:`context_keys_values`, oldest frame first; needs ``cache``);
        hist: ``(B, C, n_hist * L, h, w)`` or None; state: ``(B, n, state_dim)``; text:
        ``(B, text_len, text_dim)`` encoder states, or their per-layer keys/values from
        :meth:`text_keys_values`; condition: optional ``(B, D)``; layout: from :meth:`token_layout`;
        offset: RoPE frame offset of the whole layout (inference: the present's
        :meth:`WAMConfig.context_position` minus the layout's own). Without ``condition`` (closed-loop
        inference) a conditioner offering ``inference(B)`` supplies its deployment value.
        """
        lay, mask = layout
        cfg = self.config
        if condition is None and hasattr(self.extra_conditioner, "inference"):
            condition = self.extra_conditioner.inference(state.shape[0])
        mask, rope = self._device_mask(mask), self._rope(lay, offset)
        if ctx_kv is None:
            _check_latents("context latents", ctx, cfg, lay.n_ctx)
        elif not cache or len(ctx_kv) != len(self.backbone.blocks):
            raise ValueError("ctx_kv: one (keys, values) per backbone layer, and only with cache=True")
        elif ctx_kv[0][0].shape[1] != lay.n_ctx * lay.tokens_per_frame:
            raise ValueError(
                f"ctx_kv holds {ctx_kv[0][0].shape[1]} context tokens; the layout has {lay.n_ctx} frames "
                f"x {lay.tokens_per_frame} tokens"
            )
        if lay.n_hist:
            _check_latents("history latents", hist, cfg, lay.n_hist * lay.frames_per_block)
        if state.shape[1:] != (lay.n_blocks, cfg.state_dim):
            raise ValueError(
                f"state has shape {tuple(state.shape)}; expected (B, {lay.n_blocks}, {cfg.state_dim})"
            )
        wan = self.backbone
        parts = [] if ctx_kv is not None else [bb.patchify(wan, ctx)]
        if lay.n_hist:
            parts.append(bb.patchify(wan, hist))
        parts.append(self.state_encoder(state, condition))
        clean = torch.cat(parts, dim=1)
        text_kv = text if isinstance(text, list) else self.text_keys_values(text)
        context = Context(layout=lay, mask=mask, rope=rope, text_kv=text_kv, clean=clean)
        if cache:
            n_c = lay.n_clean
            first = n_c - clean.shape[1]  # CTX tokens whose KV came precomputed
            t = torch.zeros(clean.shape[:2], device=clean.device)
            _, temb6 = bb.time_embedding(wan, t, clean.dtype)
            _, own = bb.run_blocks(
                wan, clean, temb6, _rope_slice(rope, first, n_c), mask[first:n_c, :n_c], text_kv, ctx_kv
            )
            context.prefix_kv = (
                own
                if ctx_kv is None
                else [
                    (torch.cat([ck.to(k.dtype), k], 1), torch.cat([cv.to(v.dtype), v], 1))
                    for (ck, cv), (k, v) in zip(ctx_kv, own, strict=True)
                ]
            )
        return context

    def text_keys_values(self, text: torch.Tensor) -> list[bb.KV]:
        """Encoder states ``(B, text_len, text_dim)`` -> per-layer cross-attention keys/values."""
        wan = self.backbone
        return bb.all_text_keys_values(wan, bb.embed_text(wan, text.to(self.compute_dtype)))

    def velocity(
        self,
        context: Context,
        x_v: torch.Tensor | None,
        x_a: torch.Tensor,
        tau_v: torch.Tensor | None,
        tau_a: torch.Tensor,
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Predicted velocities of the noisy video ``(B, C, n L, h, w)`` and actions ``(B, n, H, 7)``.

        tau_v, tau_a: ``(B, n)`` per-block times (0 = noise, 1 = data); ``tau_a`` may be ``(B, n, H)``, one
        time per action step (training-time RTC's clean prefix, :mod:`wam.core.training_time_rtc`).
        """
        lay, wan, cfg = context.layout, self.backbone, self.config
        if lay.has_video != (x_v is not None):
            raise ValueError(f"x_v must be {'given' if lay.has_video else 'None'} for this layout")
        b = x_a.shape[0]
        if x_a.shape[1:] != (lay.n_blocks, cfg.action_horizon, cfg.action_dim):
            raise ValueError(
                f"noisy actions have shape {tuple(x_a.shape)}; expected (B, {lay.n_blocks}, "
                f"{cfg.action_horizon}, {cfg.action_dim})"
            )
        lp = lay.frames_per_block * lay.tokens_per_frame
        tokens, times = [], []
        if x_v is not None:
            _check_latents("noisy video latents", x_v, cfg, lay.n_blocks * lay.frames_per_block)
            tokens.append(bb.patchify(wan, x_v))
            times.append(fm.to_wan_timestep(tau_v).repeat_interleave(lp, dim=1))
        tokens.append(self.action_encoder(x_a, tau_a))
        if tau_a.ndim == 3:  # one time per action step (training-time RTC)
            times.append(fm.to_wan_timestep(tau_a).reshape(b, -1))
        else:
            times.append(fm.to_wan_timestep(tau_a).repeat_interleave(cfg.action_horizon, dim=1))
        noisy, t_noisy = torch.cat(tokens, dim=1), torch.cat(times, dim=1).float()
        n_c = lay.n_clean
        if context.prefix_kv is not None:
            x, t = noisy, t_noisy
            mask, rope = context.mask[n_c:], _rope_slice(context.rope, n_c, lay.size)
        else:
            x = torch.cat([context.clean.to(noisy.dtype), noisy], dim=1)
            t = torch.cat([torch.zeros(b, n_c, device=noisy.device), t_noisy], dim=1)
            mask, rope = context.mask, context.rope
        temb, temb6 = bb.time_embedding(wan, t, x.dtype)
        ckpt = self.gradient_checkpointing and self.training
        h, _ = bb.run_blocks(wan, x, temb6, rope, mask, context.text_kv, context.prefix_kv, ckpt)
        feats = bb.output_features(wan, h, temb)[:, -noisy.shape[1] :]
        v_v = None
        if x_v is not None:
            v_v = bb.unpatchify(
                wan,
                wan.proj_out(feats[:, : lay.n_blocks * lp]),
                lay.n_blocks * lay.frames_per_block,
                lay.grid,
            )
        v_a = self.action_decoder(feats[:, feats.shape[1] - lay.n_blocks * cfg.action_horizon :])
        return v_v, v_a

    # ------------------------------------------------------------------ checkpoints
    @classmethod
    def from_pretrained(
        cls,
        folder: str | Path,
        device: torch.device | str = "cpu",
        dtype: torch.dtype | None = None,
        components_path: str | None = None,
    ) -> WorldActionModel:
        """Load a folder written by :meth:`save_pretrained` (strict: every key must match), in eval mode.

        Built on the meta device and filled from the file, so a 5B model is not initialised first.
        ``components_path`` overrides where the frozen VAE / text encoder are found.
        """
        from accelerate import init_empty_weights

        cfg = cls.read_config(folder)
        if components_path is not None:
            cfg = cfg.replace(components_path=str(components_path))
        with init_empty_weights():
            model = cls(cfg)
        cls.load_weights_into(model, folder, device, assign=True)
        model.to(device)
        if dtype is not None:
            model.to(dtype)
        model._freeze_unused()
        return model.eval()


def _check_latents(name: str, x: torch.Tensor | None, cfg: WAMConfig, frames: int) -> None:
    h, w = cfg.latent_size
    want = (cfg.backbone.in_channels, frames, h, w)
    if x is None or x.ndim != 5 or tuple(x.shape[1:]) != want:
        got = None if x is None else tuple(x.shape)
        raise ValueError(f"{name} have shape {got}; expected (B, C={want[0]}, F={frames}, h={h}, w={w})")


def _per_frame_interpolate(
    noise: torch.Tensor, data: torch.Tensor, tau: torch.Tensor, frames: int
) -> torch.Tensor:
    """x_tau for ``(B, C, n L, h, w)`` latents with one tau per block ``(B, n)``."""
    t = tau.repeat_interleave(frames, dim=1)  # (B, n L)
    return fm.interpolate(noise.transpose(1, 2), data.transpose(1, 2), t).transpose(1, 2)


def _rope_slice(rope: bb.Rope, start: int, stop: int) -> bb.Rope:
    return bb.Rope(cos=rope.cos[:, start:stop], sin=rope.sin[:, start:stop])
