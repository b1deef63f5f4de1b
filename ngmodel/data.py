"""Training data of one object, held in memory: every training scene of every hand in a store.

Each epoch, every scene contributes a fresh random subsample of its SDF samples (``samples``
points, half inside a surface, half outside, as the store orders them). The scene order depends
only on ``(seed, epoch)`` and each batch's subsample only on ``(seed, epoch, batch)``, so a run
resumed from a checkpoint draws the same batches as an uninterrupted one.

Under DDP (``world`` processes) a batch is the batch of one optimiser step over all processes:
each process takes a contiguous slice of every batch's scenes (:func:`shard`), draws the same
points for them as a single process would, and the module weights its share of the SDF loss
(``weight``) so that the averaged gradients are those of the whole batch. Every scene is in
exactly one process's slice per epoch, so every latent code gets its gradient once per epoch.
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
    scenes_per_batch: int = 16  # scenes per optimiser step, over all processes (DDP splits them)
    on_device: bool = True  # hold the scenes on the training device and draw the batches there
    far_share: float = 0.0  # share of each scene's samples drawn (with replacement) from its free-space
    # samples, outside both surfaces by at least far_distance (the store's uniform ones, mostly); 0: the
    # paper's draw (half inside, half outside, as the store orders them)
    far_distance: float = 0.05  # normalised units (the loss's clamp delta)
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

    def to(self, device: torch.device | str) -> SceneTable:
        """This table with its tensors on ``device`` (itself where they are there already)."""
        if self.xyz.device == torch.device(device):
            return self
        move = {k: getattr(self, k).to(device) for k in ("xyz", "sdf", "contact", "hand", "index")}
        return SceneTable(**move, hands=self.hands, object=self.object, scale_m=self.scale_m, offset_m=self.offset_m)


def load_scenes(dataset, object_name: str, split: str = "train", hands: list[str] | None = None) -> SceneTable:
    """Read every scene of ``object_name`` in ``split`` into memory; clear errors for bad requests."""
    from ngdata.store import Dataset, open_dataset

    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    obj = ds.object(object_name)  # UnknownNameError lists the store's objects
    obj.verify()  # schema, digests and attributes of everything read below (StoreError names a problem)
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


def far_samples(table: SceneTable, distance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per scene, the indices of its samples outside both surfaces by at least ``distance``: (S, F),
    each row's first ``counts[s]`` entries (the rest is padding), and the counts (S,)."""
    far = (table.sdf >= distance).all(dim=2)  # (S, N)
    counts = far.sum(dim=1)
    width = max(int(counts.max()), 1)
    order = torch.argsort((~far).to(torch.int8), dim=1, stable=True)[:, :width]  # far ones first, in store order
    return order, counts


def subsample(table: SceneTable, scenes: torch.Tensor, samples: int, generator: torch.Generator,
              rows: slice = slice(None), far: tuple[torch.Tensor, torch.Tensor] | None = None, far_count: int = 0):
    """(b, samples, 3) points and (b, samples, 2) SDF of ``scenes[rows]``, half inside, half outside.

    With ``far`` (:func:`far_samples`) and ``far_count`` > 0, ``far_count`` of the outside half are
    drawn with replacement from the scene's free-space samples instead. The draw is made for all of
    ``scenes`` and then cut to ``rows``, so a process holding a slice of a batch gets the points a
    single process would get for those scenes. Where ``samples`` is all of a scene's samples and no
    far quota is asked, every one is taken in store order (no draw). ``generator`` and the table
    share a device.
    """
    N = table.xyz.shape[1]
    half, k = N // 2, min(samples // 2, N // 2)
    B = len(scenes)
    mine = scenes[rows]
    far_count = min(far_count, k) if far is not None else 0
    if k == half and far_count == 0:
        return table.xyz[mine], table.sdf[mine]
    dev = table.xyz.device
    pick_in = torch.argsort(torch.rand(B, half, generator=generator, device=dev), dim=1)[rows, :k]
    pick_out = torch.argsort(torch.rand(B, half, generator=generator, device=dev), dim=1)[rows, :k - far_count] + half
    parts = [pick_in, pick_out]
    if far_count:
        index, counts = far[0][scenes], far[1][scenes]  # (B, F), (B,)
        u = torch.rand(B, far_count, generator=generator, device=dev)
        j = (u * counts[:, None]).long().clamp(max=index.shape[1] - 1)
        parts.append(torch.gather(index, 1, j)[rows])
    pick = torch.cat(parts, dim=1)  # (b, samples)
    xyz = torch.gather(table.xyz[mine], 1, pick[..., None].expand(-1, -1, 3))
    sdf = torch.gather(table.sdf[mine], 1, pick[..., None].expand(-1, -1, 2))
    return xyz, sdf


def mixed_seed(*parts: int) -> int:
    """A 63-bit seed mixed from integers (numpy's SeedSequence)."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0] >> 1)


def epoch_order(num_scenes: int, scenes_per_batch: int, seed: int, epoch: int, world: int = 1) -> list[torch.Tensor]:
    """The batches of one epoch: a permutation of the scenes (seeded by ``seed`` and ``epoch``) cut
    into groups of ``scenes_per_batch``. A last group smaller than ``world`` joins the one before it,
    so that every process has at least one scene of every batch."""
    if num_scenes < world:
        raise NgModelError(f"{world} training processes but only {num_scenes} training scenes: use fewer devices")
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    order = torch.randperm(num_scenes, generator=g)
    batches = list(torch.split(order, scenes_per_batch))
    if len(batches) > 1 and len(batches[-1]) < world:
        batches[-2:] = [torch.cat(batches[-2:])]
    return batches


def shard(batch_size: int, rank: int, world: int) -> slice:
    """The contiguous rows of a batch of ``batch_size`` scenes that process ``rank`` of ``world`` takes
    (sizes differ by at most one)."""
    base, extra = divmod(batch_size, world)
    start = rank * base + min(rank, extra)
    return slice(start, start + base + (rank < extra))


class EpochBatches(torch.utils.data.IterableDataset):
    """Batches of one epoch (:func:`epoch_order`), this process's share of each (:func:`shard`).

    Each batch: ``scene`` (B,) the whole batch's scene indices, ``contact`` (B, P) their contact
    maps, ``local`` (b,) the positions in ``scene`` of this process's scenes, ``xyz`` (b, n, 3) and
    ``sdf`` (b, n, 2) their samples, and ``weight`` = world * b / B, the factor on this process's
    SDF loss that makes the average over processes the whole batch's mean. Tensors are on the
    table's device.
    """

    def __init__(self, table: SceneTable, conf: DataConf, seed: int, rank: int = 0, world: int = 1,
                 far: tuple[torch.Tensor, torch.Tensor] | None = None):
        """``far``: :func:`far_samples` of ``table`` computed earlier (else computed here where needed)."""
        if conf.samples < 2 or conf.samples % 2:
            raise NgModelError(f"data.samples={conf.samples}: must be an even number >= 2")
        if conf.scenes_per_batch < max(world, 1):
            raise NgModelError(f"data.scenes_per_batch={conf.scenes_per_batch}: a batch is split over the {world} "
                               "training processes, so it needs at least one scene for each")
        if not 0 <= rank < world:
            raise ValueError(f"rank {rank} of {world} processes")
        if not 0.0 <= conf.far_share <= 0.5:
            raise NgModelError(f"data.far_share={conf.far_share}: must be in [0, 0.5] (a share of the outside half)")
        self.table, self.conf, self.seed, self.epoch = table, conf, seed, 0
        self.rank, self.world = rank, world
        self.far = (far if far is not None else far_samples(table, conf.far_distance)) if conf.far_share > 0 else None
        if self.far is not None and bool((self.far[1] == 0).any()):
            bad = table.labels()[int(torch.nonzero(self.far[1] == 0)[0])]
            raise NgModelError(f"data.far_share={conf.far_share}: scene {bad} has no sample outside both surfaces by "
                               f"data.far_distance={conf.far_distance}; lower it or set data.far_share=0")
        self.far_count = round(conf.far_share * conf.samples)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def batches(self) -> list[torch.Tensor]:
        """This epoch's batches of scene indices (every process's scenes)."""
        return epoch_order(len(self.table), self.conf.scenes_per_batch, self.seed, self.epoch, self.world)

    def __len__(self) -> int:
        return len(self.batches())

    def __iter__(self):
        from ngmodel.speed import to_device

        dev = self.table.xyz.device
        batches = self.batches()
        order = to_device(torch.cat(batches), dev)  # one copy per epoch
        for b, scenes in enumerate(torch.split(order, [len(x) for x in batches])):
            g = torch.Generator(device=dev).manual_seed(mixed_seed(self.seed, self.epoch, b))
            rows = shard(len(scenes), self.rank, self.world)
            xyz, sdf = subsample(self.table, scenes, self.conf.samples, g, rows, self.far, self.far_count)
            local = torch.arange(len(scenes), device=dev)[rows]
            yield {"scene": scenes, "contact": self.table.contact[scenes], "local": local, "xyz": xyz, "sdf": sdf,
                   "weight": self.world * len(local) / len(scenes)}


class GraspDataModule(L.LightningDataModule):
    """The train split of one object (all hands), resampled every epoch."""

    def __init__(self, dataset: str, object_name: str, conf: DataConf, seed: int = 0):
        super().__init__()
        self.dataset, self.object, self.conf, self.seed = dataset, object_name, conf, seed
        self.table: SceneTable | None = None
        self._batches: EpochBatches | None = None
        self._far = None  # far_samples of the table on its device, computed once

    def setup(self, stage: str | None = None) -> None:
        if self.table is None:
            self.table = load_scenes(self.dataset, self.object, self.conf.split, self.conf.hands)
            log.info("%s: %d %s scenes of %d hands, %d SDF samples each", self.object, len(self.table),
                     self.conf.split, len(self.table.hands), self.table.xyz.shape[1])

    def train_dataloader(self):
        rank, world, table = 0, 1, self.table
        if self.trainer is not None:
            rank, world = self.trainer.global_rank, self.trainer.world_size
            if self.conf.on_device:  # batches drawn where the step runs: no copy per step
                table = self.table = self.table.to(self.trainer.strategy.root_device)
        if self.conf.far_share > 0 and (self._far is None or self._far[0].device != table.xyz.device):
            self._far = far_samples(table, self.conf.far_distance)
        self._batches = EpochBatches(table, self.conf, self.seed, rank, world, self._far)
        self._batches.set_epoch(self.trainer.current_epoch if self.trainer else 0)
        return torch.utils.data.DataLoader(self._batches, batch_size=None, num_workers=0)
