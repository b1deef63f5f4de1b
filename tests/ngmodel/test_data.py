"""The batches' sample draw: the paper's halves and the free-space quota (data.far_share)."""

import pytest
import torch

from ngmodel.data import DataConf, EpochBatches, far_samples, load_scenes
from ngmodel.errors import NgModelError


def test_halves_inside_and_outside(tiny_store):
    table = load_scenes(tiny_store, "cracker_box")
    b = next(iter(EpochBatches(table, DataConf(samples=512, scenes_per_batch=4), seed=0)))
    sdf = b["sdf"]
    assert (sdf[:, :256] < 0).any(dim=2).all() and (sdf[:, 256:] >= 0).all()


def test_far_share_draws_that_share_from_free_space(tiny_store):
    table = load_scenes(tiny_store, "cracker_box")
    conf = DataConf(samples=512, scenes_per_batch=4, far_share=0.25)
    b = next(iter(EpochBatches(table, conf, seed=0)))
    sdf = b["sdf"]
    assert (sdf[:, :256] < 0).any(dim=2).all()  # the inside half as before
    assert (sdf[:, 384:] >= 0.05).all()  # the last 128 = 0.25 x 512: outside both by the far distance
    plain = next(iter(EpochBatches(table, DataConf(samples=512, scenes_per_batch=4), seed=0)))["sdf"]
    assert (sdf[:, 256:] >= 0.05).all(dim=2).float().mean() > 3 * (plain[:, 256:] >= 0.05).all(dim=2).float().mean()
    index, counts = far_samples(table, 0.05)
    for s in range(len(table)):  # the index lists exactly each scene's free-space samples
        want = torch.nonzero((table.sdf[s] >= 0.05).all(dim=1)).flatten()
        assert torch.equal(index[s, : counts[s]], want)


def test_bad_far_settings_are_named(tiny_store):
    table = load_scenes(tiny_store, "cracker_box")
    with pytest.raises(NgModelError, match=r"data.far_share=0.6: must be in \[0, 0.5\]"):
        EpochBatches(table, DataConf(samples=512, far_share=0.6), seed=0)
    with pytest.raises(NgModelError, match="has no sample outside both surfaces by data.far_distance=5.0"):
        EpochBatches(table, DataConf(samples=512, far_share=0.25, far_distance=5.0), seed=0)
