"""A distributed, resumable epoch sampler with global-batch semantics.

Every epoch has a fixed order of sample indices, a pure function of (seed, epoch): a permutation, or
weighted draws when the datasets of a mixture carry different `weight`s. The order is cut into
`steps_per_epoch` global batches of `batch_size` (the incomplete tail is dropped, so every step sees
exactly one global batch), and rank r of W takes positions r, r + W, r + 2W, ... of each global batch.
So the union of what the ranks see at a step is exactly what a single process sees, and
`set_epoch(epoch, start_step)` resumes in the middle of an epoch without reading the skipped samples.

This is `torch.utils.data.DistributedSampler`'s job (which the reference does not use) plus the
global-batch cut and the mid-epoch start, which DistributedSampler lacks.
"""

from __future__ import annotations

from typing import Callable, Iterator

import torch
from torch.utils.data import Sampler

OrderFn = Callable[[int, torch.Generator], torch.Tensor]


class DistributedEpochSampler(Sampler[int]):
    """Indices of this rank's share of each global batch, from `start_step` to the end of the epoch."""

    def __init__(
        self,
        dataset_size: int,
        batch_size: int,
        rank: int = 0,
        world_size: int = 1,
        seed: int = 0,
        shuffle: bool = True,
        order_fn: OrderFn | None = None,
    ) -> None:
        if batch_size % world_size:
            raise ValueError(f"batch_size={batch_size} must be divisible by the number of processes ({world_size})")
        if dataset_size < batch_size:
            raise ValueError(
                f"the training set has {dataset_size} samples, fewer than batch_size={batch_size}; lower batch_size"
            )
        self.dataset_size = dataset_size
        self.batch_size = batch_size
        self.rank = rank
        self.world_size = world_size
        self.seed = seed
        self.shuffle = shuffle
        self.order_fn = order_fn
        self.epoch = 0
        self.start_step = 0

    @property
    def steps_per_epoch(self) -> int:
        return self.dataset_size // self.batch_size

    @property
    def local_batch_size(self) -> int:
        return self.batch_size // self.world_size

    def set_epoch(self, epoch: int, start_step: int = 0) -> None:
        if not 0 <= start_step <= self.steps_per_epoch:
            raise ValueError(f"start_step={start_step} is outside an epoch of {self.steps_per_epoch} steps")
        self.epoch = int(epoch)
        self.start_step = int(start_step)

    def epoch_order(self) -> torch.Tensor:
        """All indices of this epoch in global order: (steps_per_epoch * batch_size,)."""
        generator = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        if self.order_fn is not None:
            order = self.order_fn(self.dataset_size, generator)
        elif self.shuffle:
            order = torch.randperm(self.dataset_size, generator=generator)
        else:
            order = torch.arange(self.dataset_size)
        return order[: self.steps_per_epoch * self.batch_size]

    def __iter__(self) -> Iterator[int]:
        batches = self.epoch_order().reshape(self.steps_per_epoch, self.batch_size)
        mine = batches[self.start_step :, self.rank :: self.world_size]
        return iter(mine.reshape(-1).tolist())

    def __len__(self) -> int:
        return (self.steps_per_epoch - self.start_step) * self.local_batch_size
