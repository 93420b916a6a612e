"""The advantage estimator as a trainer task (``task: stage_advantage_estimator`` in a recipe).

``model``: an :class:`~.model.EstimatorConfig` — ``objective: direct`` (Stage Advantage, [Chi0])
or ``objective: value`` (the value-difference baseline), same encoder either way.

``data``: a LeRobot dataset with per-frame stage annotations; the last ``val_episodes`` episodes are
held out and give ``val_pairs`` fixed pairs for the validation loss (``val/loss_adv`` is the advantage
MSE for both objectives, so the two can be compared run to run). Pairs: :mod:`~.data`.
The state statistics (``observation.state``) go into every checkpoint's ``norm_stats.json``; the
labeller normalises with them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import nn

from data.features import STAGE_INDEX, STATE
from wam.policies.stage_advantage_estimator.model import MODEL_TYPE, AdvantageEstimator, EstimatorConfig
from wam.training.task import DatasetConfig, Datasets, Task


@dataclass(frozen=True)
class AdvantageDataConfig(DatasetConfig):
    """A recipe's ``data`` section: the dataset keys of :class:`DatasetConfig` (the dataset needs a
    per-frame stage column) plus how pairs are drawn."""

    val_pairs: int = 256  # fixed validation pairs drawn from the held-out episodes
    delta_min: int = 1  # smallest |Δ| between the two frames of a pair (frames)
    delta_max: int = 0  # largest |Δ| (0: any frame of the episode, as in [kai0])
    stage_counts: tuple[int, ...] | None = None  # K_j per conjunct (default: from the dataset)
    stage_key: str = STAGE_INDEX  # per-frame stage column: instantaneous (stage_index) or latched (stage_max)
    min_stage_frames: int = 1  # stage runs shorter than this are merged into the one before (flicker)
    cache_frames: bool = True  # decode each episode once and keep it in memory (small images)
    seed: int = 0  # seed of the fixed validation pairs

    def __post_init__(self):
        super().__post_init__()
        if self.min_stage_frames < 1:
            raise ValueError("min_stage_frames must be >= 1 (1: keep every run)")
        if self.val_pairs < 1:
            raise ValueError("val_pairs must be >= 1")
        if self.delta_min < 1 or self.delta_max < 0 or (self.delta_max and self.delta_max < self.delta_min):
            raise ValueError("need 1 <= delta_min <= delta_max, or delta_max = 0 (any frame)")


class AdvantageTask(Task):
    name = MODEL_TYPE
    ModelConfig = EstimatorConfig
    DataConfig = AdvantageDataConfig

    def build_model(self) -> nn.Module:
        return AdvantageEstimator(self.recipe.model)

    def build_datasets(self) -> Datasets:
        from wam.policies.stage_advantage_estimator.data import FixedPairs, PairDataset, PairSource
        from wam.policies.stage_advantage_estimator.stage_targets import load_episode_stages

        d: AdvantageDataConfig = self.recipe.data
        m: EstimatorConfig = self.recipe.model
        split = self.open_dataset((STATE,))
        ds = split.dataset
        if m.n_views != len(ds.names.views):
            raise ValueError(f"model.n_views={m.n_views}, but the dataset's views are {ds.names.views}")
        episodes = split.train + split.val
        stages = load_episode_stages(ds, episodes, d.stage_counts, d.stage_key, d.min_stage_frames)

        def source(eps: list[int]) -> PairSource:
            stages_of = {e: stages[e] for e in eps}
            return PairSource(ds, stages_of, split.stats[STATE], m.image_size, d.cache_frames)

        train = PairDataset(source(split.train), d.delta_min, d.delta_max)
        val = None
        if split.val:
            val = FixedPairs(source(split.val), d.val_pairs, d.delta_min, d.delta_max, seed=d.seed)
        return Datasets(train=train, val=val)

    def compute_losses(
        self, model: nn.Module, batch: Mapping[str, torch.Tensor]
    ) -> Mapping[str, torch.Tensor]:
        return model.compute_loss(batch)
