"""Device- and DDP-correctness without a GPU.

``meta`` tensors have shapes but no values, and an op that mixes a ``meta`` tensor with a CPU one
fails ("... is not on the expected device meta!"), so a step that runs on ``meta`` creates none of
its tensors on the CPU, as a step on a GPU must not. DDP runs as two CPU processes over gloo,
through the ``ngmodel train`` command that users run.
"""

import pytest
import torch

from ngmodel.data import DataConf, EpochBatches, epoch_order, load_scenes, shard
from ngmodel.errors import NgModelError
from ngmodel.evaluate import resolve_device
from ngmodel.infer import InferConf, infer_latents
from ngmodel.losses import (
    clamped_l1,
    inside_recall,
    latent_prior,
    sample_triplets,
    variable_margin_triplet,
)
from ngmodel.model import Decoder, decoder_conf
from ngmodel.module import NeuralGrasps
from ngmodel.speed import FastDropout
from tests.conftest import run_script

META = torch.device("meta")


def _module_conf(preset="paper", impl="torch", **model):
    mc = {**decoder_conf(preset, latent_dim=16, dropout_impl=impl).__dict__, **model}
    return {"model": mc, "latent": {"dim": 16}, "loss": {"triplets": 8}, "optim": {}}


def test_mixing_devices_is_what_meta_catches():
    """The check the tests below rely on: a CPU tensor inside a meta computation fails."""
    with pytest.raises(RuntimeError, match="meta"):
        torch.ones(3, device=META) * torch.ones(3)


@pytest.mark.parametrize("object_net", ["shared", "separate"])
@pytest.mark.parametrize("impl", ["torch", "fast"])
@pytest.mark.parametrize("preset", ["paper", "authors"])
def test_decoder_trains_on_meta(preset, impl, object_net):
    dec = Decoder(decoder_conf(preset, latent_dim=16, dropout_impl=impl, object_net=object_net)).to(META).train()
    x = torch.randn(2, 50, 19, device=META, requires_grad=True)
    y = dec(x)
    assert y.shape == (2, 50, 2) and y.device == META
    y.sum().backward()
    assert all(p.grad is not None and p.grad.device == META for p in dec.parameters())


def test_fast_dropout_uses_torch_dropout_off_the_cpu():
    d = FastDropout(0.2).train()
    assert d(torch.ones(64, 64, device=META)).device == META
    d(torch.ones(4, 4))  # the numpy masks on the CPU still


def test_losses_stay_on_their_device():
    pred, target = torch.randn(4, 100, device=META), torch.randn(4, 100, device=META)
    for clamp in ("both", "target_side"):
        assert clamped_l1(pred, target, clamp=clamp).device == META
    assert inside_recall(pred, target).device == META
    z = torch.randn(6, 16, device=META, requires_grad=True)
    trip = sample_triplets(6, 10, torch.Generator().manual_seed(0), device=META)
    loss, margin = variable_margin_triplet(z, torch.rand(6, 32, device=META), trip)
    assert loss.device == META and margin.shape == (10,)
    (loss + latent_prior(z, 0.01)).backward()
    assert z.grad.device == META


def test_one_training_step_on_meta(tiny_store):
    """loss_terms, backward and an Adam step with the module, the batch and the triplets on meta."""
    table = load_scenes(tiny_store, "cracker_box")
    module = NeuralGrasps(_module_conf(), len(table), seed=0).to(META).train()
    opt = module.configure_optimizers()["optimizer"]
    batch = next(iter(EpochBatches(table, DataConf(samples=256, scenes_per_batch=5), seed=0, rank=1, world=2)))
    batch = {k: v.to(META) if torch.is_tensor(v) else v for k, v in batch.items()}
    terms = module.loss_terms(batch)
    assert all(v.device == META for v in terms.values())
    opt.zero_grad()
    terms["total"].backward()
    opt.step()
    assert module.codes.weight.device == META and module.codes.weight.grad.device == META


@pytest.mark.parametrize("init", ["random", "train"])
def test_inference_batched_over_scenes_runs_on_the_modules_device(tiny_store, init):
    table = load_scenes(tiny_store, "cracker_box")
    module = NeuralGrasps(_module_conf(norm="none"), len(table), seed=0).to(META)
    z, record = infer_latents(module, table.xyz[:4], table.sdf[:4],  # CPU samples, moved to the module's device
                              InferConf(iterations=3, samples=64, init=init, init_samples=32, progress=False))
    assert z.shape == (4, 16) and z.device == META
    assert set(record["final"]) == {"sdf_object", "sdf_hand", "prior", "total"}


def test_eval_device_is_checked_in_one_line():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(NgModelError, match="device='gpu0': use auto, cpu or cuda"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(NgModelError, match="device=cuda: this machine has no CUDA GPU"):
            resolve_device("cuda")


@pytest.mark.parametrize("world", [2, 3, 4])
def test_shards_are_disjoint_cover_every_scene_and_match_one_process(tiny_store, world):
    table = load_scenes(tiny_store, "cracker_box")
    conf = DataConf(samples=512, scenes_per_batch=4)
    ranks = [EpochBatches(table, conf, seed=3, rank=r, world=world) for r in range(world)]
    for epoch in (0, 5):
        seen = []
        for r in ranks:
            r.set_epoch(epoch)
        per_rank = [list(r) for r in ranks]
        assert len({len(b) for b in per_rank}) == 1  # every process takes every step
        for step in zip(*per_rank, strict=True):
            whole = step[0]["scene"]
            assert all(torch.equal(b["scene"], whole) for b in step)  # every process knows the whole batch
            mine = [whole[b["local"]] for b in step]
            assert all(len(m) >= 1 for m in mine)
            assert torch.equal(torch.cat(mine), whole)  # the slices, in rank order, are the batch
            assert sum(b["weight"] for b in step) == pytest.approx(world)
            seen += torch.cat(mine).tolist()
        assert sorted(seen) == list(range(len(table)))  # each scene once per epoch
    # the processes draw exactly the single process's points for their scenes (9 scenes in 3s: no merge)
    ranks = [EpochBatches(table, DataConf(samples=512, scenes_per_batch=3), seed=3, rank=r, world=2) for r in (0, 1)]
    single = list(EpochBatches(table, DataConf(samples=512, scenes_per_batch=3), seed=3))
    for one, r0, r1 in zip(single, *[list(r) for r in ranks], strict=True):
        assert torch.equal(torch.cat([r0["xyz"], r1["xyz"]]), one["xyz"])
        assert torch.equal(torch.cat([r0["sdf"], r1["sdf"]]), one["sdf"])


def test_epoch_order_and_shard_edges():
    assert [len(b) for b in epoch_order(9, 4, 0, 0, world=1)] == [4, 4, 1]
    assert [len(b) for b in epoch_order(9, 4, 0, 0, world=2)] == [4, 5]  # a 1-scene batch cannot be split in two
    assert [shard(5, r, 3) for r in range(3)] == [slice(0, 2), slice(2, 4), slice(4, 5)]
    with pytest.raises(NgModelError, match="3 training processes but only 2 training scenes"):
        epoch_order(2, 4, 0, 0, world=3)


def test_batch_smaller_than_the_processes_is_refused(tiny_store):
    table = load_scenes(tiny_store, "cracker_box")
    with pytest.raises(NgModelError, match="data.scenes_per_batch=2: a batch is split over the 4 training processes"):
        EpochBatches(table, DataConf(samples=512, scenes_per_batch=2), seed=0, rank=0, world=4)


def _train(store, out, *extra):
    r = run_script("ngmodel", "train", f"dataset={store}", f"out={out}", "experiment=smoke", "model.norm=none",
                   "model.dropout=0", "trainer.precision=32-true", "data.scenes_per_batch=3", *extra, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return torch.load(out / "checkpoints" / "final.ckpt", weights_only=False)


def test_two_process_ddp_takes_the_single_process_steps_and_resumes(tiny_store, tmp_path):
    """Two gloo processes: the codes and the decoder equal a one-process run's to float tolerance
    (no dropout or BatchNorm, whose draws and statistics are per process), and a DDP run resumed
    from its epoch-1 checkpoint ends where the uninterrupted one does."""
    ddp = ("trainer.strategy=ddp", "trainer.devices=2")
    one = _train(tiny_store, tmp_path / "one", "trainer.max_epochs=2")
    two = _train(tiny_store, tmp_path / "two", *ddp, "trainer.max_epochs=2")
    assert two["global_step"] == one["global_step"] == 6  # 9 scenes in 3 steps per epoch, in both
    for k, v in one["state_dict"].items():
        torch.testing.assert_close(two["state_dict"][k], v, rtol=1e-5, atol=1e-7, msg=k)
    _train(tiny_store, tmp_path / "resumed", *ddp, "trainer.max_epochs=1")
    resumed = _train(tiny_store, tmp_path / "resumed", *ddp, "trainer.max_epochs=2", "resume=last")
    for k, v in two["state_dict"].items():
        assert torch.equal(resumed["state_dict"][k], v), k


def test_sync_batchnorm_on_cpu_is_refused_in_one_line(tiny_store, tmp_path):
    r = run_script("ngmodel", "train", f"dataset={tiny_store}", f"out={tmp_path}", "experiment=smoke",
                   "trainer.sync_batchnorm=true")
    assert r.returncode == 2
    assert "trainer.sync_batchnorm=true: torch's SyncBatchNorm runs on GPUs only" in r.stderr
    assert "Traceback" not in r.stderr



def test_a_sweep_with_ddp_is_refused_in_one_line(tiny_store, tmp_path):
    r = run_script("ngmodel", "train", "-m", f"dataset={tiny_store}", "experiment=smoke", "trainer.strategy=ddp",
                   f"hydra.sweep.dir={tmp_path}", cwd=tmp_path)
    assert r.returncode == 2 and "-m (a sweep) with trainer.strategy=ddp" in r.stderr and "Traceback" not in r.stderr
