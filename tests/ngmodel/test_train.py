"""Training on the tiny store: a step lowers the loss, two scenes overfit, resume, configs, bad input."""

import json
import shutil
from pathlib import Path

import pytest
import torch
import zarr
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from ngdata.config import CONF_DIR
from ngdata.errors import UnknownNameError
from ngdata.store import StoreError
from ngmodel.config import register_configs
from ngmodel.data import DataConf, EpochBatches, load_scenes
from ngmodel.errors import NgModelError
from ngmodel.module import NeuralGrasps
from ngmodel.train import format_metrics, module_conf, run_train


def _cfg(overrides):
    register_configs()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return OmegaConf.to_object(compose("train", overrides=overrides))


def _smoke(store, out, *extra):
    return _cfg([f"dataset={store}", "experiment=smoke", f"out={out}", *extra])


def test_one_step_lowers_the_loss(tiny_store):
    cfg = _smoke(tiny_store, "unused")
    table = load_scenes(tiny_store, "cracker_box")
    torch.manual_seed(0)
    module = NeuralGrasps(module_conf(cfg), len(table), seed=0)
    opt = module.configure_optimizers()["optimizer"]
    batch = next(iter(EpochBatches(table, DataConf(samples=512, scenes_per_batch=9), seed=0)))
    module.train()
    module.decoder.drop.p = 0.0  # no dropout: compare the same function before and after the step

    def total():
        return module.loss_terms(batch)["total"]

    before = total()
    opt.zero_grad()
    before.backward()
    opt.step()
    with torch.no_grad():
        assert total() < before


def test_two_scenes_overfit(tiny_store, tmp_path):
    cfg = _smoke(tiny_store, tmp_path, "data.hands=[barrett]", "trainer.precision=32-true", "trainer.max_epochs=500",
                 "model.layers=4", "model.width=192", "model.dropout=0", "loss.triplets=0", "data.samples=1024",
                 "optim.lr_decoder=1e-3", "optim.lr_codes=1e-2", "trainer.checkpoint_every=1000")
    # two of the barrett scenes: keep the train split to its first two grasps
    store = Path(tmp_path) / "two.zarr"
    shutil.copytree(tiny_store, store)
    from ngdata.store import editing

    with editing(store) as root:  # a deliberate edit: the digests are recorded again
        g = root["cracker_box/barrett"]
        split = g["split"][...]
        train = [i for i in range(len(split)) if split[i] == 0]
        split[train[2:]] = 2
        g["split"][...] = split
        g.attrs["split_counts"] = {"train": 2, "test": int((split == 1).sum()), "unused": int((split == 2).sum())}
    cfg.dataset = str(store)
    m = run_train(cfg)
    assert m["scenes"] == 2
    assert m["final_losses"]["sdf_object"] < 0.005 and m["final_losses"]["sdf_hand"] < 0.005, m["final_losses"]
    # the fit has the interiors, not just a small L1 (an output that never turns negative scores 0;
    # this small decoder gets about half of the hand's mostly sub-millimetre-deep samples, and of
    # the object's 0.73 to above 0.8 depending on the draw of SDF samples: data version 11's 0.73)
    assert m["final_inside_recall"]["hand"] > 0.4 and m["final_inside_recall"]["object"] > 0.6, m["final_inside_recall"]


def test_run_writes_checkpoints_metrics_and_tensorboard(tiny_store, tmp_path):
    m = run_train(_smoke(tiny_store, tmp_path))
    assert (tmp_path / "checkpoints" / "final.ckpt").exists() and (tmp_path / "checkpoints" / "last.ckpt").exists()
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert set(saved["final_losses"]) == {"sdf_object", "sdf_hand", "triplet", "prior", "total"}
    assert set(saved["final_inside_recall"]) == {"object", "hand"}
    assert all(0.0 <= v <= 1.0 for v in saved["final_inside_recall"].values())
    assert saved["epochs"] == 2 and m["scenes"] == 9
    events = list((tmp_path / "tb").rglob("events.out.tfevents*"))
    assert events and list((tmp_path / "tb").rglob("projector_config.pbtxt"))


def test_resume_takes_the_same_next_step(tiny_store, tmp_path):
    """Run 3 epochs straight; run 2, then resume to 3 from last.ckpt: the same codes and weights."""
    a = tmp_path / "a"
    run_train(_smoke(tiny_store, a, "trainer.max_epochs=3"))
    b = tmp_path / "b"
    run_train(_smoke(tiny_store, b, "trainer.max_epochs=2"))
    m = run_train(_smoke(tiny_store, b, "trainer.max_epochs=3", "resume=last"))
    assert (m["epochs"], m["resumed_from_epoch"], m["epochs_this_run"]) == (3, 2, 1)
    assert "(1 in this run, resumed at epoch 2)" in format_metrics(m)
    sa = torch.load(a / "checkpoints" / "final.ckpt", weights_only=False)["state_dict"]
    sb = torch.load(b / "checkpoints" / "final.ckpt", weights_only=False)["state_dict"]
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


_HEAVY = pytest.mark.slow  # the 12 x 512 decoders: ~40 s a step here, mostly their end-of-run diagnostics


@pytest.mark.parametrize("experiment", ["smoke", "demo", "cpu_fp32", *(pytest.param(e, marks=_HEAVY)
                                                                       for e in ("none", "cpu", "paper"))])
@pytest.mark.parametrize("model", ["paper", "authors"])
def test_every_experiment_composes_and_runs_one_step(tiny_store, tmp_path, experiment, model):
    cfg = _cfg([f"experiment={experiment}", f"model={model}", f"dataset={tiny_store}", f"out={tmp_path}",
                "trainer.max_steps=1", "data.samples=64", "trainer.progress=false"])
    assert cfg.experiment == experiment and cfg.model.preset == model
    m = run_train(cfg)
    assert m["steps"] == 1


@pytest.mark.parametrize("experiment", ["none", "smoke", "demo", "cpu", "cpu_fp32", "paper"])
@pytest.mark.parametrize("model", ["paper", "authors"])
def test_every_experiment_composes(tiny_store, tmp_path, experiment, model):
    """Every (experiment, model) pair composes and passes the settings check (the heavy ones train
    one step in `make test-slow`)."""
    from ngmodel.train import check_train_conf

    cfg = _cfg([f"experiment={experiment}", f"model={model}", f"dataset={tiny_store}", f"out={tmp_path}"])
    assert cfg.experiment == experiment and cfg.model.preset == model
    check_train_conf(cfg)


def test_cpu_fp32_is_the_cpu_schedule_with_a_smaller_decoder():
    cpu, fp32 = _cfg(["experiment=cpu"]), _cfg(["experiment=cpu_fp32"])
    assert (fp32.model.layers, fp32.model.width) == (8, 256) and (cpu.model.layers, cpu.model.width) == (12, 512)
    for key in ("data", "optim", "trainer", "latent", "loss"):
        assert getattr(fp32, key) == getattr(cpu, key), key


def test_trainer_group_composes():
    for t in ("cpu", "gpu", "ddp"):
        cfg = _cfg([f"trainer={t}"])
        assert cfg.trainer.accelerator == ("cpu" if t == "cpu" else "gpu")
        # every preset leaves bf16 to the device rule: forced bf16 is emulated, and slow, where not native
        assert cfg.trainer.precision == "auto", t
    ddp = _cfg(["trainer=ddp"]).trainer
    assert ddp.strategy == "ddp" and ddp.sync_batchnorm  # BatchNorm over the whole batch: the one-GPU step
    assert _cfg(["trainer=gpu"]).trainer.progress_every == 25 and _cfg(["trainer=cpu"]).trainer.progress_every == 1


def test_bad_inputs_fail_before_training(tiny_store, tmp_path):
    with pytest.raises(UnknownNameError, match="cracker_box"):
        run_train(_smoke(tiny_store, tmp_path, "object=soup_can"))
    with pytest.raises(UnknownNameError, match="fetch, panda, barrett"):
        run_train(_smoke(tiny_store, tmp_path, "data.hands=[fetch,allegro]"))
    newer = tmp_path / "newer.zarr"
    shutil.copytree(tiny_store, newer)
    root = zarr.open_group(str(newer), mode="r+", use_consolidated=False)
    root.attrs["schema_version"] = "2.0.0"
    zarr.consolidate_metadata(str(newer))
    with pytest.raises(StoreError, match="schema version 2.0.0"):
        run_train(_smoke(newer, tmp_path))
    root.attrs["schema_version"] = "1.0.0"
    g = root["cracker_box/panda"]
    g["split"][...] = 1  # no training grasps for panda
    zarr.consolidate_metadata(str(newer))
    with pytest.raises(NgModelError, match="hand panda has no train grasps"):
        run_train(_smoke(newer, tmp_path))
    run_train(_smoke(tiny_store, tmp_path / "ok"))
    with pytest.raises(NgModelError, match="latent size 16 in the checkpoint, latent.dim=32"):
        run_train(_smoke(tiny_store, tmp_path / "ok", "latent.dim=32", "resume=last"))


@pytest.mark.parametrize("override, words", [
    ("latent.dim=0", "latent.dim=0: must be a whole number >= 1"), ("latent.sigma=0", "latent.sigma=0.0: must be"),
    ("data.samples=0", "data.samples=0: must be an even number >= 2"), ("model.skip=[40]", "model.skip=[40]"),
    ("optim.lr_codes=-1", "optim.lr_codes=-1.0"), ("trainer.max_steps=0", "trainer.max_steps=0"),
    ("seed=-1", "seed=-1: must be a whole number >= 0"), ("data.far_share=2", "data.far_share=2.0"),
])
def test_nonsensical_settings_are_refused_before_any_work(tmp_path, override, words):
    from ngmodel.train import check_train_conf

    cfg = _smoke(tmp_path / "nowhere.zarr", tmp_path / "out", override)
    with pytest.raises(NgModelError, match=words.replace("[", r"\[").replace("]", r"\]")):
        run_train(cfg)
    assert not (tmp_path / "out").exists()
    check_train_conf(_smoke(tmp_path / "nowhere.zarr", tmp_path / "out"))  # the smoke settings pass


def test_more_samples_than_the_store_holds_is_a_warning_naming_both(tmp_path, caplog):
    from ngmodel.train import warn_capped_samples

    cfg = _smoke(tmp_path / "nowhere.zarr", tmp_path / "out", "data.samples=10000000")
    warn_capped_samples(cfg, 4000)
    assert "data.samples=10000000: the store holds 4000 SDF samples per scene; each epoch takes all 4000" in caplog.text
    caplog.clear()
    warn_capped_samples(cfg, 10_000_000)
    assert caplog.text == ""


def test_summary_prints_weighted_loss_terms():
    """The summary shows each term as it enters the total, and labels a raw value with its weight."""
    m = {"object": "cracker_box", "scenes": 9, "hands": ["fetch"], "epochs": 2, "seconds": 1.0,
         "points_per_second": 10.0, "precision": "32-true", "checkpoint": "x.ckpt",
         "final_losses": {"sdf_object": 0.012, "triplet": 0.2, "prior": 6508.68789, "total": 0.05},
         "loss_weights": {"sdf_object": 1.0, "triplet": 0.1, "prior": 1e-8}}
    text = format_metrics(m)
    assert "sdf_object 0.012," in text and "triplet 0.02 (raw 0.2 x 0.1)" in text
    assert "prior 6.51e-05 (raw 6509 x 1e-08)" in text and "prior 6508" not in text


def test_experiment_paper_is_the_published_settings():
    """experiment=paper: appendix B and the authors' schedule, with no deviation left in."""
    c = _cfg(["experiment=paper"])
    assert (c.model.layers, c.model.width, c.model.norm, c.model.dropout, c.model.dropout_layers) == (12, 512, "batch",
                                                                                                      0.2, 12)
    assert c.model.dropout_impl == "torch" and c.latent.dim == 128 and c.latent.sigma == 0.01
    assert (c.loss.weight_object, c.loss.weight_hand, c.loss.triplet_weight, c.loss.margin_scale) == (1, 1, 1, 1)
    assert (c.loss.delta, c.loss.clamp, c.loss.prior_weight) == (0.05, "both", 1 / 20000)
    assert (c.data.samples, c.data.scenes_per_batch, c.trainer.max_epochs) == (20000, 16, 2000)
    assert c.data.far_share == 0  # the store's halves, nothing more
    assert (c.optim.lr_decoder, c.optim.lr_codes, c.optim.step_epochs, c.optim.gamma) == (5e-4, 1e-3, 500, 0.5)
    cpu = _cfg(["experiment=cpu_fp32"])  # the CPU experiments name their deviations
    assert (cpu.loss.triplet_weight, cpu.loss.margin_scale, cpu.loss.clamp, cpu.model.dropout_impl) == (
        0.1, None, "target_side", "fast")
    assert cpu.data.far_share == 0.25 and _cfg(["experiment=cpu"]).data.far_share == 0.25


def test_max_time_stops_at_an_epoch_end_and_resume_goes_on_from_there(tiny_store, tmp_path):
    m = run_train(_smoke(tiny_store, tmp_path, "trainer.max_epochs=100000", "trainer.max_time=00:00:00:01",
                         "diagnose.chamfer=false"))
    assert 1 <= m["epochs"] < 100000
    assert m["steps"] == 3 * m["epochs"]  # whole epochs (9 scenes in batches of 4): the timer is read at epoch ends
    last = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)
    assert last["global_step"] == m["steps"]  # last.ckpt is where it stopped, not the last periodic one
    m2 = run_train(_smoke(tiny_store, tmp_path, f"trainer.max_epochs={m['epochs'] + 1}", "resume=last",
                          "diagnose.chamfer=false"))
    assert (m2["epochs"], m2["resumed_from_epoch"]) == (m["epochs"] + 1, m["epochs"])


def test_separate_object_net_trains_and_loads(tiny_store, tmp_path):
    """model.object_net=separate through a run and back from its checkpoint: the object output is the
    same for every trained code, the hand output is not."""
    from ngmodel.evaluate import load_model

    m = run_train(_smoke(tiny_store, tmp_path, "model.object_net=separate", "trainer.max_epochs=2"))
    assert m["steps"] > 0
    module = load_model(tmp_path / "checkpoints" / "final.ckpt").eval()
    assert module.decoder.object_mlp is not None
    xyz = torch.rand(1, 30, 3) - 0.5
    codes = module.codes.weight.detach()[:2]
    with torch.no_grad():
        out = module(codes, xyz.expand(2, -1, -1))
    torch.testing.assert_close(out[0, :, 0], out[1, :, 0])
    assert (out[0, :, 1] - out[1, :, 1]).abs().max() > 0


def test_a_new_run_into_a_finished_run_folder_is_refused(smoke_run, tmp_path, capsys):
    """out= holding a finished run and no resume=: refused before any work (its final.ckpt kept); the CLI
    says so in one line before Hydra writes into the folder."""
    from ngmodel.cli import main as ngmodel_main
    from ngmodel.errors import NgModelError
    from ngmodel.train import run_train

    final = smoke_run / "checkpoints" / "final.ckpt"
    before = (final.stat().st_mtime_ns, final.read_bytes())
    listing = sorted(p.name for p in smoke_run.iterdir())
    with pytest.raises(NgModelError, match=r"out=.* holds a finished run \(checkpoints/final.ckpt\): use another "
                                           r"out=, or resume=last to continue it"):
        run_train(_smoke("/nowhere.zarr", smoke_run))
    assert ngmodel_main(["train", f"out={smoke_run}", "dataset=/nowhere.zarr"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"ngmodel train: error: out={smoke_run} holds a finished run" in err, err
    assert (final.stat().st_mtime_ns, final.read_bytes()) == before
    assert sorted(p.name for p in smoke_run.iterdir()) == listing  # no .hydra/ written into it
