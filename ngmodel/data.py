"""Training data of one object, held in memory: every training scene of every hand in a store.

Each epoch, every scene contributes a fresh random subsample of its SDF samples (``samples``
points, half inside a surface, half outside, as the store orders them). The subsample and the
scene order depend only on ``(seed, epoch)``, so a run resumed from a checkpoint draws the same
batches as an uninterrupted one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import lightning as L
import numpy as np
import torch

from ngmodel.errors import NgModelError

log = logging.getLogger(__name__)


@dataclass
class DataConf:
    """``data.*``: what one epoch and one step see."""

    samples: int = 20000  # SDF samples per scene per epoch (even)
    scenes_per_batch: int = 16
    hands: list[str] | None = None  # None: every hand of the object in the store
    split: str = "train"


@dataclass
class SceneTable:
    """The scenes of one object and split as tensors (normalised units)."""

    xyz: torch.Tensor  # (S, N, 3) float32
    sdf: torch.Tensor  # (S, N, 2) float32, first N/2 inside
    contact: torch.Tensor  # (S, P) float32
    hand: torch.Tensor  # (S,) int64 index into hands
    index: torch.Tensor  # (S,) int64 scene index within its hand group
    hands: list[str]
    object: str
    scale_m: float
    offset_m: np.ndarray

    def __len__(self) -> int:
        return len(self.hand)

    def labels(self) -> list[str]:
        return [f"{self.hands[h]}/{i}" for h, i in zip(self.hand.tolist(), self.index.tolist(), strict=True)]


def load_scenes(dataset, object_name: str, split: str = "train", hands: list[str] | None = None) -> SceneTable:
    """Read every scene of ``object_name`` in ``split`` into memory; clear errors for bad requests."""
    from ngdata.store import Dataset, open_dataset

    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    obj = ds.object(object_name)  # UnknownNameError lists the store's objects
    hands = list(hands or obj.hands)
    xyz, sdf, contact, hand_ids, idx = [], [], [], [], []
    for k, h in enumerate(hands):
        hd = obj.hand(h)  # UnknownNameError lists the object's hands
        ids = hd.split_indices(split)
        if len(ids) == 0:
            raise NgModelError(f"{ds.path}: hand {h} has no {split} grasps of {object_name}; drop it with "
                               f"data.hands=[...] (present: {', '.join(obj.hands)})")
        x = hd.array("sdf_xyz")[ids]
        v = hd.array("sdf_value")[ids]
        xyz.append(x)
        sdf.append(v)
        contact.append(hd.array("contact_map")[ids])
        hand_ids += [k] * len(ids)
        idx += ids.tolist()
    return SceneTable(torch.from_numpy(np.concatenate(xyz)), torch.from_numpy(np.concatenate(sdf)),
                      torch.from_numpy(np.concatenate(contact)), torch.tensor(hand_ids), torch.tensor(idx),
                      hands, object_name, obj.scale_m, obj.offset_m)


def subsample(table: SceneTable, scenes: torch.Tensor, samples: int, generator: torch.Generator):
    """(B, samples, 3) points and (B, samples, 2) SDF of ``scenes``, half inside, half outside."""
    N = table.xyz.shape[1]
    half, k = N // 2, min(samples // 2, N // 2)
    B = len(scenes)
    pick_in = torch.argsort(torch.rand(B, half, generator=generator), dim=1)[:, :k]
    pick_out = torch.argsort(torch.rand(B, half, generator=generator), dim=1)[:, :k] + half
    pick = torch.cat([pick_in, pick_out], dim=1)  # (B, samples)
    xyz = torch.gather(table.xyz[scenes], 1, pick[..., None].expand(-1, -1, 3))
    sdf = torch.gather(table.sdf[scenes], 1, pick[..., None].expand(-1, -1, 2))
    return xyz, sdf


class EpochBatches(torch.utils.data.IterableDataset):
    """Batches of one epoch: a seeded scene permutation cut into ``scenes_per_batch`` groups."""

    def __init__(self, table: SceneTable, conf: DataConf, seed: int):
        if conf.samples < 2 or conf.samples % 2:
            raise NgModelError(f"data.samples={conf.samples}: must be an even number >= 2")
        self.table, self.conf, self.seed, self.epoch = table, conf, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return -(-len(self.table) // self.conf.scenes_per_batch)

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(len(self.table), generator=g)
        for start in range(0, len(order), self.conf.scenes_per_batch):
            scenes = order[start:start + self.conf.scenes_per_batch]
            xyz, sdf = subsample(self.table, scenes, self.conf.samples, g)
            yield {"scene": scenes, "xyz": xyz, "sdf": sdf, "contact": self.table.contact[scenes]}


class GraspDataModule(L.LightningDataModule):
    """The train split of one object (all hands), resampled every epoch."""

    def __init__(self, dataset: str, object_name: str, conf: DataConf, seed: int = 0):
        super().__init__()
        self.dataset, self.object, self.conf, self.seed = dataset, object_name, conf, seed
        self.table: SceneTable | None = None
        self._batches: EpochBatches | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.table is None:
            self.table = load_scenes(self.dataset, self.object, self.conf.split, self.conf.hands)
            log.info("%s: %d %s scenes of %d hands, %d SDF samples each", self.object, len(self.table),
                     self.conf.split, len(self.table.hands), self.table.xyz.shape[1])

    def train_dataloader(self):
        self._batches = EpochBatches(self.table, self.conf, self.seed)
        self._batches.set_epoch(self.trainer.current_epoch if self.trainer else 0)
        return torch.utils.data.DataLoader(self._batches, batch_size=None, num_workers=0)
