"""A PyTorch ``Dataset`` over one object's scenes in a store (torch is imported here only).

Each item is one grasp scene: a balanced random subsample of its SDF samples (half inside a
surface, half outside, as the store orders them), its contact map and its identity. The subsample
is seeded by ``(seed, epoch, item)``; call :meth:`GraspScenes.set_epoch` to draw fresh ones.
"""

from __future__ import annotations

import numpy as np
import torch

from ngdata.store import Dataset, open_dataset


class GraspScenes(torch.utils.data.Dataset):
    """Scenes of ``object_name`` in ``split`` (all hands unless ``hands``), normalised units.

    Items: ``xyz`` (n, 3) float32, ``sdf`` (n, 2) float32 (object, hand), ``contact_map`` (P,)
    float32, ``hand`` (int index into ``self.hands``), ``index`` (scene index within its hand),
    ``item`` (position in this dataset). ``samples=None`` returns every stored sample.
    """

    def __init__(self, dataset: str | Dataset, object_name: str, split: str = "train",
                 hands: list[str] | None = None, samples: int | None = 20000, seed: int = 0):
        self.ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
        self.object = self.ds.object(object_name)
        self.hands = list(hands or self.object.hands)
        self.scenes = self.ds.scenes(object_name, split, self.hands)
        if samples is not None and (samples < 2 or samples % 2):
            raise ValueError(f"samples={samples}: must be an even number >= 2 (half inside, half outside)")
        self.samples, self.seed, self.epoch = samples, seed, 0
        self._hand = {h: self.object.hand(h) for h in self.hands}

    def __len__(self) -> int:
        return len(self.scenes)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __getitem__(self, item: int) -> dict:
        hand, i = self.scenes[item]
        h = self._hand[hand]
        xyz, sdf = h.sdf(i)
        if self.samples is not None:
            half = len(xyz) // 2
            rng = np.random.default_rng([self.seed, self.epoch, item])
            k = min(self.samples // 2, half)
            pick = np.concatenate([rng.choice(half, k, replace=False), half + rng.choice(half, k, replace=False)])
            xyz, sdf = xyz[pick], sdf[pick]
        return {"xyz": torch.from_numpy(np.ascontiguousarray(xyz, np.float32)),
                "sdf": torch.from_numpy(np.ascontiguousarray(sdf, np.float32)),
                "contact_map": torch.from_numpy(h.array("contact_map", i).astype(np.float32)),
                "hand": self.hands.index(hand), "index": i, "item": item}
