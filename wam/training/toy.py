"""A tiny regression task for testing and benchmarking the trainer without the world-action model.

Model: an MLP with dropout (exercises the RNG state). Data: ``y = tanh(x W) + noise``, ``x`` drawn once
from ``data.seed`` (or read from ``data.path/toy.pt``), with a random input jitter drawn in
``__getitem__`` (exercises per-item seeding). Losses: ``loss`` (MSE) and ``loss_l1`` (logged only).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from wam.core.fileio import atomic_write
from wam.core.schema import input_path
from wam.training.task import Datasets, Task


@dataclass(frozen=True)
class ToyModelConfig:
    in_dim: int = 16
    hidden: int = 64
    depth: int = 2
    out_dim: int = 7
    dropout: float = 0.1

    def __post_init__(self):
        if min(self.in_dim, self.hidden, self.depth, self.out_dim) < 1:
            raise ValueError("in_dim, hidden, depth and out_dim must be >= 1")
        if not 0 <= self.dropout < 1:
            raise ValueError("dropout must lie in [0, 1)")


@dataclass(frozen=True)
class ToyDataConfig:
    path: str = input_path("", "dir")  # optional folder holding toy.pt (see write_toy_dataset)
    n_samples: int = 256
    n_val: int = 32
    jitter: float = 0.01  # std of the per-item input noise
    seed: int = 0

    def __post_init__(self):
        if self.n_samples < 1 or self.n_val < 0:
            raise ValueError("n_samples must be >= 1 and n_val >= 0")


class ToyMLP(nn.Module):
    def __init__(self, cfg: ToyModelConfig):
        super().__init__()
        layers, d = [], cfg.in_dim
        for _ in range(cfg.depth):
            layers += [nn.Linear(d, cfg.hidden), nn.GELU(), nn.Dropout(cfg.dropout)]
            d = cfg.hidden
        layers.append(nn.Linear(d, cfg.out_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in_dim) -> (B, out_dim)``."""
        return self.net(x)


def make_toy_tensors(n: int, in_dim: int, out_dim: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, in_dim, generator=g)
    w = torch.randn(in_dim, out_dim, generator=g) / in_dim**0.5
    y = torch.tanh(x @ w) + 0.05 * torch.randn(n, out_dim, generator=g)
    return x, y


def write_toy_dataset(folder: str | Path, n: int, in_dim: int = 16, out_dim: int = 7, seed: int = 0) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    x, y = make_toy_tensors(n, in_dim, out_dim, seed)
    atomic_write(folder / "toy.pt", lambda tmp: torch.save({"x": x, "y": y}, tmp))
    return folder


class ToyDataset(Dataset):
    def __init__(self, x: torch.Tensor, y: torch.Tensor, jitter: float):
        self.x, self.y, self.jitter = x, y, jitter

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {"x": self.x[i] + self.jitter * torch.randn_like(self.x[i]), "y": self.y[i]}


class ToyTask(Task):
    name = "toy_mlp"  # outside the policy-type registry: recipes name it wam.training.toy:ToyTask
    ModelConfig = ToyModelConfig
    DataConfig = ToyDataConfig

    def _tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        d, m = self.recipe.data, self.recipe.model
        if d.path:
            blob = torch.load(Path(d.path) / "toy.pt", weights_only=True)
            return blob["x"], blob["y"]
        return make_toy_tensors(d.n_samples + d.n_val, m.in_dim, m.out_dim, d.seed)

    def build_model(self) -> nn.Module:
        return ToyMLP(self.recipe.model)

    def build_datasets(self) -> Datasets:
        x, y = self._tensors()
        n_val = self.recipe.data.n_val
        n_train = len(x) - n_val
        val = ToyDataset(x[n_train:], y[n_train:], 0.0) if n_val else None
        return Datasets(train=ToyDataset(x[:n_train], y[:n_train], self.recipe.data.jitter), val=val)

    def compute_losses(self, model: nn.Module, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        err = model(batch["x"]).float() - batch["y"]
        return {"loss": err.pow(2).mean(), "loss_l1": err.abs().mean()}

    def norm_stats(self):
        from data.features import ACTION
        from data.normalize import compute_stats

        _, y = self._tensors()
        return compute_stats({ACTION: [np.asarray(y, dtype=np.float64)]}, bins=256)
