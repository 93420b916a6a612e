"""The world-action model as a trainer task (``task: world_action_model`` in a recipe).

``model``: every :class:`~.config.WAMConfig` field (the variant switches ``align`` /
``condition`` / ``self_feedback``, the backbone, the layout, the frozen components) plus where the
weights start: ``pretrained`` (a diffusers Wan folder: backbone weights, and its ``vae/``,
``text_encoder/``, ``tokenizer/``) or random, then optionally ``init_from`` (a WAM checkpoint).

``data``: a LeRobot dataset (``wam-data collect`` output or the public LIBERO set) cut into clips
whose geometry follows the model (blocks, frames per block, action horizon, image size, one extra
video block for self-feedback); the last ``val_episodes`` episodes are held out for the validation loss.
The normalisation statistics (``observation.state``, ``action``) go into every checkpoint.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from data.features import ACTION, STATE
from wam.core.schema import input_path
from wam.policies.world_action_model.config import MODEL_TYPE, WAMConfig
from wam.training.task import DatasetConfig, Datasets, Task

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WAMModelSection(WAMConfig):
    """A recipe's ``model`` section: the WAMConfig fields plus the initial weights."""

    components_path: str | None = dataclasses.field(default=None, metadata={"path": "dir"})
    pretrained: str = input_path("", "dir")  # diffusers Wan folder ("" = random backbone)
    init_from: str = input_path("", "dir")  # a WAM checkpoint folder whose weights start the run

    def model_config(self) -> WAMConfig:
        """The pure :class:`WAMConfig` (what ``model_config.json`` holds)."""
        return WAMConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(WAMConfig)})


@dataclass(frozen=True)
class WAMDataConfig(DatasetConfig):
    """A recipe's ``data`` section: the dataset keys of :class:`DatasetConfig` plus the clip sampling."""

    frame_stride: int = 3  # action steps between consecutive video frames
    start_stride: int = 1  # spacing of clip starts within an episode
    advantage_key: str | None = None  # per-frame column with the stage-advantage indicator
    cache_frames: bool = False  # decode each episode once and keep it in memory (small datasets)

    def __post_init__(self):
        super().__post_init__()
        if self.frame_stride < 1 or self.start_stride < 1:
            raise ValueError("frame_stride and start_stride must be >= 1")


class WAMTask(Task):
    name = MODEL_TYPE
    ModelConfig = WAMModelSection
    DataConfig = WAMDataConfig

    def build_model(self) -> nn.Module:
        from wam.core import checkpoint_folder as checkpoint
        from wam.policies.world_action_model.model import WorldActionModel

        sec: WAMModelSection = self.recipe.model
        cfg = sec.model_config()
        self._check_window(cfg)
        if sec.pretrained:
            overrides = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(WAMConfig)
                         if f.name not in ("backbone", "components_path")}
            if cfg.components_path:
                overrides["components_path"] = cfg.components_path
            model, report = WorldActionModel.from_wan_pretrained(sec.pretrained, **overrides)
            if model.config.backbone != cfg.backbone:
                diff = {f.name: (getattr(cfg.backbone, f.name), getattr(model.config.backbone, f.name))
                        for f in dataclasses.fields(cfg.backbone)
                        if getattr(cfg.backbone, f.name) != getattr(model.config.backbone, f.name)}
                raise ValueError(f"model.pretrained={sec.pretrained}: its transformer config differs from "
                                 f"the recipe's model.backbone (recipe, folder): {diff}")
            if report.missing or report.unexpected:
                log.warning("backbone from %s: %d missing, %d unexpected keys", sec.pretrained,
                            len(report.missing), len(report.unexpected))
        else:
            model = WorldActionModel(cfg)
        if sec.init_from:
            state = checkpoint.load_weights(sec.init_from)
            model.load_state_dict(state, strict=True)
        return model

    def _check_window(self, cfg: WAMConfig) -> None:
        """The checkpoints this run starts from (``init_from``, ``resume_from``) hold the recipe's window."""
        from wam.core import checkpoint_folder as checkpoint

        r = self.recipe
        starts = [("model.init_from", r.model.init_from)] if r.model.init_from else []
        if r.resume_from in ("latest", "auto"):
            ckpts = checkpoint.list_checkpoints(r.output_dir)
            full = [p for _, p in ckpts if (p / checkpoint.TRAINER_STATE).is_dir()]
            if full:
                starts.append((f"resume_from={r.resume_from}", str(full[-1])))
        elif r.resume_from:
            starts.append(("resume_from", r.resume_from))
        for key, folder in starts:
            from wam.policies.world_action_model.model import WorldActionModel

            got = WorldActionModel.read_config(folder).window
            if got != cfg.window:
                raise ValueError(
                    f"{key}: {folder}/{checkpoint.MODEL_CONFIG} was trained with window={got}, but the "
                    f"recipe has model.window={cfg.window}; train on with the checkpoint's window "
                    f"(model.window={got})"
                )

    def build_datasets(self) -> Datasets:
        from torch.utils.data import ConcatDataset

        from data.clips import CachedWAMClipDataset, WAMClipDataset, collate_clips
        from data.reader import LeRobotDataset

        d: WAMDataConfig = self.recipe.data
        cfg = self.recipe.model.model_config()
        try:  # the rule lives in clip_config; the recipe's keys are named here, before any data is read
            clip = cfg.clip_config(d.frame_stride, d.start_stride, d.advantage_key)
        except ValueError as e:
            raise ValueError(
                f"data.frame_stride={d.frame_stride} x model.frames_per_block={cfg.frames_per_block} != "
                f"model.action_horizon={cfg.action_horizon}: a block's video must span its action chunk, so "
                "that each block's context frame is the observation at its first action step"
            ) from e
        splits = self.open_datasets((STATE, ACTION))
        clip_class = CachedWAMClipDataset if d.cache_frames else WAMClipDataset

        def clips(root, eps: list[int], stats) -> WAMClipDataset:
            return clip_class(LeRobotDataset(root, episodes=eps, check_videos=False), clip, stats)

        train, weights = self.mix(
            [clips(s.dataset.root, s.train, s.stats) for s in splits], [len(s.train) for s in splits]
        )
        vals = [clips(s.dataset.root, s.val, s.stats) for s in splits if s.val]
        val = (vals[0] if len(vals) == 1 else ConcatDataset(vals)) if vals else None
        return Datasets(train=train, val=val, collate_fn=collate_clips, train_weights=weights)

    def compute_losses(self, model: nn.Module, batch: Mapping[str, Any]) -> Mapping[str, torch.Tensor]:
        return model.compute_loss(dict(batch))
