"""Deterministic, resumable data order for the trainer.

Every epoch is one permutation of the dataset drawn from ``(seed, epoch)`` alone, cut into equal
shards for the ranks (the tail that does not fill a global batch is dropped). The position in the
stream is ``(epoch, batches done in that epoch)``: resuming starts the sampler right there without
reading the skipped samples.

Randomness inside ``dataset[i]`` (augmentation) is made a function of the position in the stream
too: the dataset is wrapped in :class:`SeededDataset`, which seeds Python's, NumPy's and torch's
global RNGs once per batch from ``(seed, epoch, first index)`` (and, in the main process, restores
them afterwards), so a batch gets the same augmentation whether it is read by a worker, by the main
process, before or after a resume.
Datasets that keep a private ``np.random.Generator`` of their own are outside this guarantee.
"""

from __future__ import annotations

import atexit
import os
import random
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, get_worker_info


@dataclass
class DataPosition:
    epoch: int = 0
    batch: int = 0  # batches of this rank's shard already consumed in `epoch`


def _item_seed(seed: int, epoch: int, index: int) -> int:
    return (seed * 1_000_003 + epoch * 998_244_353 + index * 1_000_000_007) % (2**63 - 1)


class SeededDataset(Dataset):
    """Reads a batch of ``(epoch, i)`` keys with the RNGs seeded from ``(seed, epoch, first i)``.

    The DataLoader hands each batch's keys to one process at once (``__getitems__``), so seeding
    once per batch makes every item's randomness a function of the batch alone (cheap: one reseed
    per batch, not per item).
    """

    def __init__(self, dataset: Dataset, seed: int):
        self.dataset = dataset
        self.seed = seed

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> Any:
        return self.__getitems__([key])[0]

    def __getitems__(self, keys: list[tuple[int, int]]) -> list[Any]:
        epoch, first = keys[0]
        s = _item_seed(self.seed, epoch, first)
        in_main = get_worker_info() is None
        if in_main:
            saved = random.getstate(), np.random.get_state(), torch.random.get_rng_state()
        random.seed(s)
        np.random.seed(s % 2**32)
        torch.default_generator.manual_seed(s)  # CPU only: torch.manual_seed also queues CUDA seeding (slow)
        try:
            return [self.dataset[i] for _, i in keys]
        finally:
            if in_main:
                random.setstate(saved[0])
                np.random.set_state(saved[1])
                torch.random.set_rng_state(saved[2])


class ShardedSampler(Sampler):
    """Yields ``(epoch, index)`` keys of one rank's shard of one epoch, from a batch offset on."""

    def __init__(
        self,
        n: int,
        batch_size: int,
        rank: int,
        world: int,
        seed: int,
        shuffle: bool = True,
        weights: Sequence[float] | None = None,
    ):
        """``weights``: ``(n,)`` per-sample weights (a training mixture): each epoch then draws its ``n``
        samples with replacement in proportion to them (seeded by ``seed`` and the epoch, so resume is
        exact); None: a permutation of all ``n``."""
        self.n, self.batch_size, self.rank, self.world = n, batch_size, rank, world
        self.seed, self.shuffle = seed, shuffle
        self.weights = None if weights is None else torch.as_tensor(np.asarray(weights, np.float64))
        if self.weights is not None and (
            self.weights.shape != (n,) or not torch.isfinite(self.weights).all() or (self.weights < 0).any()
            or self.weights.sum() <= 0
        ):
            raise ValueError(f"sampler weights: need {n} finite weights >= 0 with a positive sum")
        self.epoch, self.start_batch = 0, 0
        if self.batches_per_epoch == 0:
            raise ValueError(
                f"the dataset has {n} samples, fewer than one global batch "
                f"({world} ranks x batch_size {batch_size} = {world * batch_size})"
            )

    @property
    def batches_per_epoch(self) -> int:
        return (self.n // self.world) // self.batch_size

    def set_position(self, epoch: int, start_batch: int = 0) -> None:
        self.epoch, self.start_batch = epoch, start_batch

    def _order(self) -> list[int]:
        if not self.shuffle:
            return list(range(self.n))
        g = torch.Generator().manual_seed(self.seed * 7919 + self.epoch)
        if self.weights is not None:
            return torch.multinomial(self.weights, self.n, replacement=True, generator=g).tolist()
        return torch.randperm(self.n, generator=g).tolist()

    def __iter__(self) -> Iterator[tuple[int, int]]:
        per_rank = self.batches_per_epoch * self.batch_size
        shard = self._order()[: per_rank * self.world][self.rank :: self.world]
        for i in shard[self.start_batch * self.batch_size :]:
            yield (self.epoch, i)

    def __len__(self) -> int:
        return (self.batches_per_epoch - self.start_batch) * self.batch_size


def _worker_init(_: int) -> None:
    """Leave a spawned worker with ``os._exit`` once its loop ends: interpreter teardown there can run
    native destructors (e.g. of open video decoders) that abort the process and fail the shutdown."""
    atexit.register(os._exit, 0)


def make_loader(
    dataset: Dataset,
    *,
    batch_size: int,
    rank: int,
    world: int,
    seed: int,
    num_workers: int,
    collate_fn: Callable | None,
    shuffle: bool = True,
    pin_memory: bool = False,
    weights: Sequence[float] | None = None,
) -> tuple[DataLoader, ShardedSampler]:
    """A per-rank DataLoader over ``SeededDataset(dataset)`` and the sampler that positions it
    (``weights``: per-sample, :class:`ShardedSampler`)."""
    sampler = ShardedSampler(len(dataset), batch_size, rank, world, seed, shuffle, weights)
    loader = DataLoader(
        SeededDataset(dataset, seed),
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate_fn,
        drop_last=True,
        pin_memory=pin_memory,
        # an explicit generator keeps worker start-up from drawing on the global RNG
        generator=torch.Generator().manual_seed(seed + rank),
        # Workers are spawned, not forked: a fork inherits a parent whose decoder / OpenMP thread pools
        # were in use (e.g. after a validation pass in the main process) and can hang on their locks.
        # Persistent, so the start-up (imports, unpickling the dataset) is paid once per run.
        multiprocessing_context="spawn" if num_workers > 0 else None,
        persistent_workers=num_workers > 0,
        worker_init_fn=_worker_init if num_workers > 0 else None,
        prefetch_factor=2 if num_workers > 0 else None,
    )
    return loader, sampler


class BatchStream:
    """Endless batches across epochs, tracking :class:`DataPosition` (batches handed out)."""

    def __init__(self, loader: DataLoader, sampler: ShardedSampler, position: DataPosition):
        self.loader, self.sampler = loader, sampler
        self.position = DataPosition(position.epoch, position.batch)
        self._it: Iterator | None = None

    def next(self) -> Any:
        while True:
            if self._it is None:
                if self.position.batch >= self.sampler.batches_per_epoch:
                    self.position = DataPosition(self.position.epoch + 1, 0)
                self.sampler.set_position(self.position.epoch, self.position.batch)
                self._it = iter(self.loader)
            try:
                batch = next(self._it)
            except StopIteration:
                self._it = None
                self.position = DataPosition(self.position.epoch + 1, 0)
                continue
            self.position = DataPosition(self.position.epoch, self.position.batch + 1)
            return batch

    def close(self) -> None:
        it, self._it = self._it, None
        if it is not None and hasattr(it, "_shutdown_workers"):
            it._shutdown_workers()


def to_device(batch: Any, device: torch.device) -> Any:
    """Move every tensor of a nested batch (dict / list / tuple) to ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)) and batch and any(isinstance(v, (torch.Tensor, dict)) for v in batch):
        return type(batch)(to_device(v, device) for v in batch)
    return batch
