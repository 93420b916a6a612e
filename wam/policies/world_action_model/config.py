"""Configuration of the world-action model: one frozen dataclass, named configs, and [WAM-AC]'s variants.

[WAM-AC]'s four rows (Table 1) are four settings of the same switches (:data:`VARIANTS`):

============== ======== ========= ============= =====================================================
variant        align λ  condition self_feedback  what changes
============== ======== ========= ============= =====================================================
action_only    0        False     False         no video tokens at all (cheap)
alignment      1        False     False         video loss trains the backbone; action cannot read it
joint          1        True      False         action and video blocks attend to each other
self_feedback  1        True      True          video target one block ahead; the newest generated
                                                block is fed back as a clean context block
============== ======== ========= ============= =====================================================

``align`` may be any float λ >= 0 (the weight of the video loss); with λ = 0 the video loss is reported
but detached, so it never reaches the backbone. ``align = 0`` with ``condition = True`` is the fifth
cell of the 2 x 2 design (conditioning without alignment).

In every variant a block's state and action tokens read the present: the ``window`` most recent
context frames (the real observation at the block's start and the ``window - 1`` before it, one action
chunk apart), under teacher forcing as at inference (:mod:`~.masks`).

Training times: ``time_sampling = "uniform"`` draws tau ~ U[0, 1] ([WAM-AC] Eq. 1, the default of
every recipe); ``"shifted"`` is Wan's timestep shift ([Wan2.2], ``time_shift``), kept as an option.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from wam.policies.world_action_model import POLICY_TYPE

if TYPE_CHECKING:
    from data.clips import ClipConfig

MODEL_TYPE = POLICY_TYPE.name  # the one home of the name: the registration
VAE_TEMPORAL_FACTOR = 4  # Wan2.2 VAE (and the pixel codec): 1 + 4k frames -> 1 + k latent frames
WAN22_VAE_SPATIAL_FACTOR = 16  # Wan2.2 VAE: patch 2 x three 2x downsamples; checked against the VAE folder

# diffusers WanTransformer3DModel config of Wan2.2-TI2V-5B (4,999,787,712 parameters).
WAN22_TI2V_5B_TRANSFORMER: dict[str, Any] = {
    "patch_size": (1, 2, 2),
    "num_attention_heads": 24,
    "attention_head_dim": 128,
    "in_channels": 48,
    "out_channels": 48,
    "text_dim": 4096,
    "freq_dim": 256,
    "ffn_dim": 14336,
    "num_layers": 30,
    "cross_attn_norm": True,
    "qk_norm": "rms_norm_across_heads",
    "eps": 1e-6,
    "image_dim": None,
    "added_kv_proj_dim": None,
    "rope_max_seq_len": 1024,
    "pos_embed_seq_len": None,
}

# Keys of a diffusers Wan config that must be unset here (image conditioning is not used).
_UNSUPPORTED_WAN_KEYS = ("image_dim", "added_kv_proj_dim", "pos_embed_seq_len")


@dataclass(frozen=True)
class WanBackboneConfig:
    """The ``WanTransformer3DModel`` arguments the model uses (see diffusers' class for their meaning)."""

    num_layers: int = 30
    num_attention_heads: int = 24
    attention_head_dim: int = 128
    ffn_dim: int = 14336
    in_channels: int = 48
    out_channels: int = 48
    text_dim: int = 4096
    freq_dim: int = 256
    patch_size: tuple[int, int, int] = (1, 2, 2)
    cross_attn_norm: bool = True
    qk_norm: str = "rms_norm_across_heads"
    eps: float = 1e-6
    rope_max_seq_len: int = 1024

    def __post_init__(self) -> None:
        object.__setattr__(self, "patch_size", tuple(int(p) for p in self.patch_size))
        if len(self.patch_size) != 3 or self.patch_size[0] != 1:
            raise ValueError(
                f"backbone.patch_size {self.patch_size}: expected (1, ph, pw) (one latent frame "
                "per token row, so a block of latent frames is a whole number of tokens)"
            )
        if self.in_channels != self.out_channels:
            raise ValueError(
                f"backbone.in_channels {self.in_channels} != out_channels {self.out_channels}: "
                "the video head predicts a velocity in the input latent space"
            )
        if self.attention_head_dim < 6 or self.attention_head_dim % 2:
            raise ValueError(
                f"backbone.attention_head_dim {self.attention_head_dim}: needs an even size >= 6 "
                "(Wan splits it into t/h/w rotary parts)"
            )

    @property
    def inner_dim(self) -> int:
        """Hidden size of every token: heads x head dim (3072 for Wan2.2-TI2V-5B)."""
        return self.num_attention_heads * self.attention_head_dim

    def to_diffusers(self) -> dict[str, Any]:
        """Keyword arguments for ``diffusers.WanTransformer3DModel``."""
        out = dataclasses.asdict(self)
        out.update({k: None for k in _UNSUPPORTED_WAN_KEYS})
        return out

    @classmethod
    def from_diffusers(cls, config: Mapping[str, Any], where: str = "Wan config") -> WanBackboneConfig:
        """From a diffusers Wan transformer config dict (``config.json``); private ``_*`` keys ignored."""
        for key in _UNSUPPORTED_WAN_KEYS:
            if config.get(key) is not None:
                raise ValueError(
                    f"{where}: {key}={config[key]!r} is set; image-conditioned Wan variants "
                    "are not supported (expected None, as in Wan2.2-TI2V-5B)"
                )
        names = {f.name for f in dataclasses.fields(cls)}
        known = names | set(_UNSUPPORTED_WAN_KEYS) | {"window_size", "add_img_emb"}
        unknown = [k for k in config if not k.startswith("_") and k not in known]
        if unknown:
            raise ValueError(f"{where}: unknown WanTransformer3DModel keys {unknown}")
        return cls(**{k: config[k] for k in names if k in config})


@dataclass(frozen=True)
class WAMConfig:
    """Everything that defines a world-action model (saved as ``model_config.json``).

    Layout: a clip is one clean context latent frame and ``n_blocks`` blocks; a block is
    ``frames_per_block`` video frames (``frames_per_block / 4`` latent frames), one state token and an
    ``action_horizon``-step action chunk. Images are the two views side by side, ``image_size = (H, W)``.
    """

    backbone: WanBackboneConfig = field(default_factory=WanBackboneConfig)
    # --- the switches (see the module docstring)
    align: float = 1.0
    condition: bool = True
    self_feedback: bool = False
    # self-feedback training only (both 0 = [WAM-AC]'s teacher forcing, the default). Per sample and block:
    # with probability feedback_dropout the ground-truth HIST block is replaced by the still block (the
    # block's context frame repeated over its frames and encoded: what inference feeds on an episode's
    # first query, "nothing moves"); the other HIST blocks get noise, (1 - s) x + s eps with
    # s ~ U[0, feedback_noise].
    feedback_dropout: float = 0.0
    feedback_noise: float = 0.0
    # causal window: context frames (real observations one action chunk apart, one latent frame each)
    # every token of a block reads: the present and the window - 1 before it; 1 <= window <= n_blocks.
    # The same window in training (teacher forcing) and inference (the cross-step context cache).
    window: int = 4
    # --- token layout
    n_blocks: int = 4
    frames_per_block: int = 8
    action_horizon: int = 24
    action_dim: int = 7
    state_dim: int = 8
    image_size: tuple[int, int] = (160, 320)
    # --- frozen components
    codec: Literal["wan_vae", "pixel_patch"] = "wan_vae"
    pixel_patch: int = 16  # PixelPatchCodec only (tiny CPU configs)
    text_encoder: Literal["umt5", "byte"] = "umt5"
    text_len: int = 512
    components_path: str | None = None  # diffusers Wan folder holding vae/, text_encoder/, tokenizer/
    # --- flow matching (wam.core.flow_matching)
    time_sampling: Literal["uniform", "shifted"] = "uniform"
    time_shift: float = 5.0
    shared_time: bool = False  # True: an action block uses its video block's tau
    inference_steps: int = 10
    inference_shift: float = 1.0
    # --- training-time real-time chunking (wam.core.training_time_rtc): per sample, the first d ~ {0..D}
    # actions of each clip's first block enter clean (tau = 1 per action token) and out of the loss, so the
    # checkpoint continues a committed prefix (--execution rtc_trained); 0 = off
    rtc_max_delay: int = 0
    rtc_delay_decay: float = 0.0
    # --- stage-advantage conditioning (wam.policies.advantage_conditioning); off by default
    advantage_condition: bool = False  # learned embedding of batch["advantage"] added to every state token
    advantage_dropout: float = 0.1  # training: P(indicator -> "unknown"), so both branches are learned
    advantage_deploy: Literal["positive", "negative", "none"] = "positive"  # the value used at inference
    advantage_weight_negative: float = 1.0  # action-loss weight of blocks labelled negative (1: no weighting)

    def __post_init__(self) -> None:
        if isinstance(self.backbone, Mapping):
            object.__setattr__(self, "backbone", WanBackboneConfig(**self.backbone))
        object.__setattr__(self, "image_size", tuple(int(x) for x in self.image_size))
        object.__setattr__(self, "align", float(self.align))
        self._validate()

    def _validate(self) -> None:
        def fail(msg: str) -> None:
            raise ValueError(f"WAMConfig: {msg}")

        if not math.isfinite(self.align) or self.align < 0:
            fail(f"align={self.align}: expected a finite weight >= 0")
        if self.self_feedback and not self.condition:
            fail("self_feedback=True needs condition=True (self-feedback is joint denoising plus the shift)")
        for name in ("feedback_dropout", "feedback_noise"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                fail(f"{name}={value}: expected a number in [0, 1]")
            if value and not self.self_feedback:
                fail(f"{name}={value} is set but self_feedback=False: only self-feedback feeds a block back")
        if not 0 <= self.rtc_max_delay < self.action_horizon or not self.rtc_delay_decay >= 0:
            fail(
                f"rtc_max_delay={self.rtc_max_delay} must lie in [0, action_horizon={self.action_horizon}) "
                f"and rtc_delay_decay={self.rtc_delay_decay} be >= 0"
            )
        if self.rtc_max_delay and self.self_feedback:
            fail("rtc_max_delay with self_feedback: a self-feedback model runs whole chunks only")
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            fail(f"window={self.window!r}: expected an integer >= 1 (context frames a block reads)")
        if self.window > self.n_blocks:
            fail(
                f"window={self.window} is longer than the clip: a clip of n_blocks={self.n_blocks} holds "
                f"{self.n_blocks} context frames, so training could never teach a block to read "
                f"{self.window}; use window <= {self.n_blocks}"
            )
        for name in (
            "n_blocks",
            "frames_per_block",
            "action_horizon",
            "action_dim",
            "state_dim",
            "text_len",
            "inference_steps",
            "pixel_patch",
        ):
            if getattr(self, name) < 1:
                fail(f"{name}={getattr(self, name)}: expected >= 1")
        if self.frames_per_block % VAE_TEMPORAL_FACTOR:
            fail(f"frames_per_block={self.frames_per_block}: expected a multiple of {VAE_TEMPORAL_FACTOR}")
        if self.codec not in ("wan_vae", "pixel_patch"):
            fail(f"codec={self.codec!r}: expected 'wan_vae' or 'pixel_patch'")
        if self.text_encoder not in ("umt5", "byte"):
            fail(f"text_encoder={self.text_encoder!r}: expected 'umt5' or 'byte'")
        if self.time_sampling not in ("uniform", "shifted"):
            fail(f"time_sampling={self.time_sampling!r}: expected 'uniform' or 'shifted'")
        if self.time_shift <= 0 or self.inference_shift <= 0:
            fail("time_shift and inference_shift must be > 0")
        if not 0 <= self.advantage_dropout <= 1:
            fail(f"advantage_dropout={self.advantage_dropout}: expected a probability in [0, 1]")
        if not 0 <= self.advantage_weight_negative <= 1:
            fail(f"advantage_weight_negative={self.advantage_weight_negative}: expected a weight in [0, 1]")
        if self.advantage_deploy not in ("positive", "negative", "none"):
            fail(f"advantage_deploy={self.advantage_deploy!r}: expected 'positive', 'negative' or 'none'")
        h, w = self.image_size
        _, ph, pw = self.backbone.patch_size
        sf = self.spatial_factor
        if h % (sf * ph) or w % (sf * pw):
            fail(
                f"image_size={self.image_size}: each side must be a multiple of codec factor {sf} x "
                f"backbone patch {(ph, pw)}"
            )
        if self.codec == "pixel_patch" and self.backbone.in_channels != 3 * self.pixel_patch**2:
            fail(
                f"codec 'pixel_patch' with pixel_patch={self.pixel_patch} gives {3 * self.pixel_patch**2} "
                f"latent channels, but backbone.in_channels={self.backbone.in_channels}"
            )

    # ------------------------------------------------------------------ derived layout
    @property
    def has_video(self) -> bool:
        """Whether video tokens exist (False only for action-only: no video loss and nothing reads it)."""
        return self.align > 0 or self.condition

    @property
    def video_shift(self) -> int:
        """1 under self-feedback: the video target of action block i is time block i + 1."""
        return 1 if self.self_feedback else 0

    @property
    def n_video_blocks(self) -> int:
        """Time blocks of video a training clip must hold (n_blocks, + 1 under self-feedback)."""
        return self.n_blocks + self.video_shift

    @property
    def video_frames(self) -> int:
        """T of the batch's ``video``: 1 context frame + ``n_video_blocks * frames_per_block``."""
        return 1 + self.n_video_blocks * self.frames_per_block

    @property
    def latent_frames_per_block(self) -> int:
        return self.frames_per_block // VAE_TEMPORAL_FACTOR

    @property
    def latent_frames(self) -> int:
        """F of the batch's ``latents``: 1 + ``n_video_blocks * latent_frames_per_block``."""
        return 1 + self.n_video_blocks * self.latent_frames_per_block

    def context_position(self, step: int) -> int:
        """RoPE frame of the context frame observed at control step ``step`` of an episode.

        A block of ``action_horizon`` steps spans ``latent_frames_per_block`` latent frames, so the
        observation at step t sits at ``floor(t L / H)``; observations one chunk apart are exactly L
        frames apart, as the context frames of consecutive blocks in a training clip.
        """
        return (int(step) * self.latent_frames_per_block) // self.action_horizon

    def clip_config(self, frame_stride: int | None = None, start_stride: int = 1,
                    advantage_key: str | None = None) -> ClipConfig:
        """The training clip geometry of this model (:class:`data.clips.ClipConfig`): blocks, video blocks,
        frames per block, horizon and image size from the config. ``frame_stride`` (action steps between
        video frames) defaults to the only one a block's video can span its chunk with,
        ``action_horizon / frames_per_block``; any other is a ``ValueError``."""
        from data.clips import ClipConfig

        fs = self.action_horizon // self.frames_per_block if frame_stride is None else frame_stride
        if fs * self.frames_per_block != self.action_horizon:
            raise ValueError(
                f"frame_stride={fs} x frames_per_block={self.frames_per_block} != action_horizon="
                f"{self.action_horizon}: a block's video must span its action chunk"
            )
        return ClipConfig(
            n_blocks=self.n_blocks, n_video_blocks=self.n_video_blocks,
            frames_per_block=self.frames_per_block,
            action_horizon=self.action_horizon, frame_stride=fs, height=self.image_size[0],
            width=self.image_size[1], start_stride=start_stride, advantage_key=advantage_key,
        )

    @property
    def spatial_factor(self) -> int:
        return self.pixel_patch if self.codec == "pixel_patch" else WAN22_VAE_SPATIAL_FACTOR

    @property
    def latent_size(self) -> tuple[int, int]:
        """``(h, w)`` of one latent frame."""
        return self.image_size[0] // self.spatial_factor, self.image_size[1] // self.spatial_factor

    @property
    def tokens_per_frame(self) -> int:
        _, ph, pw = self.backbone.patch_size
        h, w = self.latent_size
        return (h // ph) * (w // pw)

    @property
    def variant(self) -> str:
        if not self.has_video:
            return "action_only"
        if self.self_feedback:
            return "self_feedback"
        if self.condition:
            return "joint" if self.align > 0 else "condition_only"
        return "alignment"

    def replace(self, **changes: Any) -> WAMConfig:
        return dataclasses.replace(self, **changes)


VARIANTS: dict[str, dict[str, Any]] = {
    "action_only": {"align": 0.0, "condition": False, "self_feedback": False},
    "alignment": {"align": 1.0, "condition": False, "self_feedback": False},
    "joint": {"align": 1.0, "condition": True, "self_feedback": False},
    "self_feedback": {"align": 1.0, "condition": True, "self_feedback": True},
}

TINY_BACKBONE = WanBackboneConfig(
    num_layers=2,
    num_attention_heads=2,
    attention_head_dim=32,
    ffn_dim=128,
    in_channels=3 * 16 * 16,
    out_channels=3 * 16 * 16,
    text_dim=32,
    freq_dim=64,
)

CONFIGS: dict[str, WAMConfig] = {
    # 2 CPU cores: its step costs are in benchmarks/results/world_action_model.md.
    "tiny": WAMConfig(
        backbone=TINY_BACKBONE,
        image_size=(64, 128),
        codec="pixel_patch",
        pixel_patch=16,
        text_encoder="byte",
        text_len=32,
        inference_steps=5,
    ),
    # [WAM-AC]'s model (Appendix C): Wan2.2-TI2V-5B [Wan2.2], Wan2.2 VAE and UMT5 from `components_path`.
    "wan22_ti2v_5b": WAMConfig(
        backbone=WanBackboneConfig.from_diffusers(WAN22_TI2V_5B_TRANSFORMER),
        time_sampling="uniform",
        inference_steps=10,
        inference_shift=5.0,
    ),
}


def get_config(name: str, variant: str | None = None, **overrides: Any) -> WAMConfig:
    """A named config (:data:`CONFIGS`), optionally set to one of :data:`VARIANTS`, with overrides."""
    if name not in CONFIGS:
        raise KeyError(f"unknown model config {name!r}; known: {sorted(CONFIGS)}")
    changes: dict[str, Any] = {}
    if variant is not None:
        if variant not in VARIANTS:
            raise KeyError(f"unknown variant {variant!r}; known: {sorted(VARIANTS)}")
        changes.update(VARIANTS[variant])
    changes.update(overrides)
    return dataclasses.replace(CONFIGS[name], **changes)
