"""``ngmodel train``: fit the auto-decoder on one object of a dataset store (Hydra app logic).

The run folder (``out``, Hydra's run dir) receives ``checkpoints/`` (``last.ckpt`` every
``trainer.checkpoint_every`` epochs, ``final.ckpt``), ``.hydra/`` (the resolved config),
``tb/`` (TensorBoard: losses by term, learning rates, the codes as a projector embedding) and
``metrics.json`` (final losses by term, timings).
"""

from __future__ import annotations

import json
import logging
import os
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from ngdata.config import ObjectConf, object_label
from ngmodel.data import DataConf, GraspDataModule
from ngmodel.diagnose import DiagnoseConf
from ngmodel.errors import NgModelError
from ngmodel.model import DecoderConf
from ngmodel.module import LatentConf, LossConf, NeuralGrasps, OptimConf, split_terms
from ngmodel.speed import resolve_precision, tune_allocator

log = logging.getLogger(__name__)
warnings.filterwarnings("ignore", message=r".*IterableDataset.*has `__len__` defined")
warnings.filterwarnings("ignore", message=r".*LeafSpec.*is deprecated")
# under DDP the TensorBoard curves are rank 0's slice; metrics.json has the means over the processes
warnings.filterwarnings("ignore", message=r".*sync_dist=True.*when logging on epoch level in distributed")
for _name in ("lightning.pytorch.utilities.rank_zero", "lightning.pytorch.trainer.connectors.checkpoint_connector"):
    logging.getLogger(_name).setLevel(logging.WARNING)


@dataclass
class TrainerConf:
    """``trainer.*``: where and how Lightning runs."""

    accelerator: str = "cpu"  # cpu | gpu | auto
    devices: Any = 1
    strategy: str = "auto"  # auto | ddp (each process takes a slice of every batch: ngmodel.data)
    num_nodes: int = 1
    sync_batchnorm: bool = False  # under DDP: BatchNorm statistics over the whole batch (every process's
    # slice), so the step is the single-process step; off: each process normalises by its own slice
    precision: str = "auto"  # auto (bf16-mixed where the device computes bf16 natively, else 32-true:
    # ngmodel.speed.resolve_precision) | bf16-mixed | 32-true | 16-mixed (GPU)
    max_epochs: int = 2000
    checkpoint_every: int = 50  # epochs between last.ckpt saves
    log_every_n_steps: int = 10
    compile: bool = False  # torch.compile the decoder (bench/gpu.py measures it)
    threads: int | None = None  # CPU threads (None: all cores)
    max_steps: int = -1  # stop after this many optimiser steps (-1: after max_epochs)
    max_time: str | None = None  # stop at the first epoch end after this wall-clock time, "DD:HH:MM:SS"
    # (counted over resumed runs too); final.ckpt and last.ckpt then hold that epoch, resume=last goes on
    progress: bool = True
    progress_every: int = 1  # steps between progress-bar refreshes (each reads the logged values: on a GPU
    # a host synchronisation, so trainer=gpu and ddp refresh every 25)


@dataclass
class TrainConf:
    """``ngmodel train``: the whole configuration (conf/train.yaml and its groups)."""

    dataset: str = "outputs/demo/dataset/dataset.zarr"  # a store folder or packed zip
    object: ObjectConf = field(default_factory=ObjectConf)  # group object/ (the store's object of that name)
    seed: int = 0
    out: str = "outputs/train/${experiment}/${object_label:${object.name_or_path}}"
    resume: str | None = None  # a checkpoint path, or "last" (the run folder's last.ckpt)
    experiment: str = "none"  # set by the experiment/ group (for the record)
    data: DataConf = field(default_factory=DataConf)
    model: DecoderConf = field(default_factory=DecoderConf)
    latent: LatentConf = field(default_factory=LatentConf)
    loss: LossConf = field(default_factory=LossConf)
    optim: OptimConf = field(default_factory=OptimConf)
    trainer: TrainerConf = field(default_factory=TrainerConf)
    diagnose: DiagnoseConf = field(default_factory=DiagnoseConf)


def check_train_conf(cfg: TrainConf) -> TrainConf:
    """Refuse training settings that make no sense (``latent.dim=0``, a negative learning rate, a dropout
    of 1, ...) before any work, with one line naming the setting. (The store-dependent ones, such as
    ``data.samples`` above what the store holds per scene, are looked at once the store is open.)"""
    from ngmodel.errors import require, require_number

    require_number("seed", cfg.seed, 0, 2**32 - 1, whole=True)  # Lightning draws a random seed outside that
    d, m, lat, loss, opt, t = cfg.data, cfg.model, cfg.latent, cfg.loss, cfg.optim, cfg.trainer
    require_number("latent.dim", lat.dim, 1, whole=True)
    require_number("latent.sigma", lat.sigma, 0, low_open=True)
    if lat.max_norm is not None:
        require_number("latent.max_norm", lat.max_norm, 0, low_open=True)
    require(_is_int(d.samples) and d.samples >= 2 and d.samples % 2 == 0, "data.samples", d.samples,
            "must be an even number >= 2 (half inside, half outside)")
    require_number("data.scenes_per_batch", d.scenes_per_batch, 1, whole=True)
    require_number("data.far_share", d.far_share, 0, 1)
    require_number("data.far_distance", d.far_distance, 0, low_open=True)
    require_number("model.layers", m.layers, 1, whole=True)
    require_number("model.width", m.width, 1, whole=True)
    require(0 <= m.dropout < 1 if isinstance(m.dropout, int | float) else False, "model.dropout", m.dropout,
            "must be a probability in [0, 1)")
    require_number("model.dropout_layers", m.dropout_layers, 0, whole=True)
    bad_skip = [k for k in m.skip if not (_is_int(k) and 0 <= k < m.layers)]
    require(not bad_skip, "model.skip", list(m.skip), f"hidden layers are 0..{m.layers - 1}")
    require_number("model.object_layers", m.object_layers, 1, whole=True)
    require_number("model.object_width", m.object_width, 1, whole=True)
    require_number("loss.delta", loss.delta, 0, low_open=True)
    for key in ("weight_object", "weight_hand", "triplet_weight", "prior_weight"):
        require_number(f"loss.{key}", getattr(loss, key), 0)
    require_number("loss.triplets", loss.triplets, 0, whole=True)
    if loss.margin_scale is not None:
        require_number("loss.margin_scale", loss.margin_scale, 0, low_open=True)
    require_number("optim.lr_decoder", opt.lr_decoder, 0, low_open=True)
    require_number("optim.lr_codes", opt.lr_codes, 0, low_open=True)
    require_number("optim.step_epochs", opt.step_epochs, 1, whole=True)
    require_number("optim.gamma", opt.gamma, 0, low_open=True)
    require_number("trainer.max_epochs", t.max_epochs, 1, whole=True)
    require_number("trainer.checkpoint_every", t.checkpoint_every, 1, whole=True)
    require_number("trainer.log_every_n_steps", t.log_every_n_steps, 1, whole=True)
    require_number("trainer.num_nodes", t.num_nodes, 1, whole=True)
    require_number("trainer.progress_every", t.progress_every, 1, whole=True)
    require(_is_int(t.max_steps) and (t.max_steps == -1 or t.max_steps >= 1), "trainer.max_steps", t.max_steps,
            "must be -1 (no limit: max_epochs) or a whole number >= 1")
    if t.threads is not None:
        require_number("trainer.threads", t.threads, 1, whole=True)
    return cfg


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def warn_capped_samples(cfg: TrainConf, stored: int) -> None:
    """``data.samples`` above the SDF samples the store holds per scene: each epoch takes all of them (the
    draw is capped), which a WARNING says with both numbers."""
    if cfg.data.samples > stored:
        log.warning("data.samples=%d: the store holds %d SDF samples per scene; each epoch takes all %d",
                    cfg.data.samples, stored, stored)


def module_conf(cfg: TrainConf) -> dict:
    model = asdict(cfg.model)
    model["latent_dim"] = cfg.latent.dim
    return {"model": model, "latent": asdict(cfg.latent), "loss": asdict(cfg.loss), "optim": asdict(cfg.optim)}


def resolve_resume(cfg: TrainConf) -> Path | None:
    if not cfg.resume:
        return None
    path = Path(cfg.out) / "checkpoints" / "last.ckpt" if cfg.resume == "last" else Path(cfg.resume)
    if not path.exists():
        raise NgModelError(f"resume={cfg.resume}: no checkpoint at {path}")
    return path


def check_fresh_out(out, resume) -> None:
    """A new run (no ``resume=``) into a folder that holds a finished run is refused before any work: it
    would replace that run's final.ckpt and mix two runs' checkpoints and logs in one folder."""
    if resume:
        return
    final = Path(out) / "checkpoints" / "final.ckpt"
    if final.exists() or final.is_symlink():
        raise NgModelError(f"out={out} holds a finished run (checkpoints/final.ckpt): use another out=, or "
                           "resume=last to continue it")


def check_checkpoint(path: Path, conf: dict, num_scenes: int, labels: list[str], object_name: str) -> int:
    """Refuse a checkpoint that does not match this run's latent size, scenes or object; returns
    how many epochs it had trained (those a resumed run does not repeat)."""
    from ngmodel.evaluate import read_torch_file

    ck = read_torch_file(path, "resume")  # random bytes, text or an empty file: one line naming it
    hp = ck.get("hyper_parameters", {})
    old = hp.get("conf", {})
    if old.get("latent", {}).get("dim") != conf["latent"]["dim"]:
        raise NgModelError(f"{path}: latent size {old.get('latent', {}).get('dim')} in the checkpoint, "
                           f"latent.dim={conf['latent']['dim']} in this run")
    if hp.get("num_scenes") != num_scenes or list(hp.get("labels") or []) != labels:
        raise NgModelError(f"{path}: trained on {hp.get('num_scenes')} scenes, this run has {num_scenes} "
                           f"of {object_name} (another object, split or store?)")
    for key in ("model",):
        if old.get(key) != conf[key]:
            raise NgModelError(f"{path}: model settings differ from this run ({old.get(key)} vs {conf[key]})")
    progress = ck.get("loops", {}).get("fit_loop", {}).get("epoch_progress", {}).get("current", {})
    if "processed" in progress:  # Lightning's count of the epochs whose training steps all ran
        return int(progress["processed"])
    return int(ck.get("epoch", -1)) + 1


def build_trainer(cfg: TrainConf, out: Path, callbacks=None):
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint, Timer, TQDMProgressBar
    from lightning.pytorch.loggers import TensorBoardLogger

    t = cfg.trainer
    bar = [TQDMProgressBar(refresh_rate=max(1, t.progress_every))] if t.progress else []
    # checked at epoch ends (Lightning's max_time checks every step, under DDP a broadcast per step)
    timer = [Timer(duration=t.max_time, interval="epoch")] if t.max_time else []
    ckpt = ModelCheckpoint(dirpath=out / "checkpoints", save_last=True, save_top_k=1,  # the latest epoch file + last.ckpt
                           every_n_epochs=max(1, t.checkpoint_every), save_on_train_epoch_end=True)
    return L.Trainer(
        accelerator=t.accelerator, devices=t.devices, strategy=t.strategy, num_nodes=t.num_nodes,
        precision=resolve_precision(t.precision, t.accelerator), max_epochs=t.max_epochs, log_every_n_steps=t.log_every_n_steps,
        logger=TensorBoardLogger(str(out), name="tb", version=""), callbacks=[ckpt, *bar, *timer, *(callbacks or [])],
        enable_progress_bar=t.progress, reload_dataloaders_every_n_epochs=1,
        max_steps=t.max_steps, default_root_dir=str(out), sync_batchnorm=t.sync_batchnorm,
        use_distributed_sampler=False,  # ngmodel.data shards the batches itself
        deterministic=False, enable_model_summary=False, num_sanity_val_steps=0,
    )


def processes_per_node(t: TrainerConf) -> int:
    """How many training processes this node runs (``trainer.devices`` resolved)."""
    d = t.devices
    if isinstance(d, (list, tuple)):
        return len(d)
    if isinstance(d, str) and d != "auto":
        d = int(d) if d.strip().lstrip("-").isdigit() else len(d.split(","))
    if d in (-1, "auto"):
        if t.accelerator in ("gpu", "cuda") or (t.accelerator == "auto" and torch.cuda.is_available()):
            return max(torch.cuda.device_count(), 1)
        return 1
    return int(d)


def run_train(cfg: TrainConf, callbacks=None) -> dict:
    """Train (or resume); returns the metrics (also ``<out>/metrics.json``)."""
    import lightning as L

    check_train_conf(cfg)
    if cfg.trainer.sync_batchnorm and cfg.trainer.accelerator == "cpu":
        raise NgModelError("trainer.sync_batchnorm=true: torch's SyncBatchNorm runs on GPUs only; set it false "
                           "(each process normalises by its own slice) or use model.norm=weight|none")
    out = Path(cfg.out)
    check_fresh_out(cfg.out, cfg.resume)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.trainer.threads or cfg.trainer.accelerator == "cpu":  # the node's cores shared by its processes
        share = max(1, (os.cpu_count() or 1) // processes_per_node(cfg.trainer))
        torch.set_num_threads(cfg.trainer.threads or share)
    if cfg.trainer.accelerator == "cpu":
        tune_allocator()  # activation-sized buffers reused instead of page-faulted in per op
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    object_name = object_label(cfg.object.name_or_path)
    dm = GraspDataModule(cfg.dataset, object_name, cfg.data, seed=cfg.seed)
    dm.setup()  # errors about the store, the object or a hand come here, before any training
    table = dm.table
    warn_capped_samples(cfg, table.xyz.shape[1])
    conf = module_conf(cfg)
    labels = table.labels()
    resume = resolve_resume(cfg)
    start_epoch = 0 if resume is None else check_checkpoint(resume, conf, len(table), labels, object_name)
    from ngdata.store import open_dataset

    ds = open_dataset(cfg.dataset)
    module = NeuralGrasps(conf, len(table), labels=labels, seed=cfg.seed, object=object_name, hands=table.hands,
                          dataset=str(cfg.dataset), dataset_build_key=ds.attrs.get("build_key"))
    callbacks = list(callbacks or [])
    chamfer = None
    if cfg.diagnose.chamfer:
        from ngmodel.diagnose import TrainChamfer, train_row_clouds

        chamfer = TrainChamfer(cfg.diagnose, train_row_clouds(ds, object_name, table, cfg.diagnose.scenes_per_hand))
        callbacks.append(chamfer)
    if cfg.trainer.compile:
        module.decoder.compile()  # in place: the state_dict keys (and checkpoints) stay those of the plain decoder
    trainer = build_trainer(cfg, out, callbacks)
    t0 = time.time()
    trainer.fit(module, datamodule=dm, ckpt_path=str(resume) if resume else None,
                weights_only=True)  # tensors and plain data only: a pickled callable is refused, not run
    seconds = time.time() - t0
    trainer.save_checkpoint(out / "checkpoints" / "final.ckpt")  # every process calls it; rank 0 writes
    if trainer.global_rank == 0 and cfg.trainer.max_time and trainer.current_epoch < cfg.trainer.max_epochs:
        # stopped by max_time at an epoch end: resume=last goes on from here, not from the last periodic checkpoint
        import shutil

        shutil.copyfile(out / "checkpoints" / "final.ckpt", out / "checkpoints" / "last.ckpt")
    samples = min(cfg.data.samples, table.xyz.shape[1])
    points = len(table) * samples * max(trainer.current_epoch - start_epoch, 1)  # this call's epochs, all processes
    final_losses, final_diag = split_terms(module.last_epoch_terms)
    metrics = {
        "object": object_name, "dataset": str(cfg.dataset), "experiment": cfg.experiment, "scenes": len(table),
        "hands": table.hands, "epochs": trainer.current_epoch, "steps": trainer.global_step,
        "resumed_from_epoch": start_epoch, "epochs_this_run": trainer.current_epoch - start_epoch,
        "seconds": seconds, "points_per_second": points / max(seconds, 1e-9),  # both of this run's epochs
        "final_losses": final_losses,  # raw terms of the last epoch (mean over its steps)
        "loss_weights": {"sdf_object": cfg.loss.weight_object, "sdf_hand": cfg.loss.weight_hand,
                         "triplet": cfg.loss.triplet_weight, "prior": cfg.loss.prior_weight},
        "final_inside_recall": final_diag.get("inside", {}),  # share of the last epoch's inside samples predicted inside
        "final_inside_precision": final_diag.get("precision", {}),  # share of those predicted inside that are
        "final_hand_l1_by_skin_distance": final_diag.get("hand_l1", {}),  # bands: ngmodel.losses.SKIN_BANDS
        "train_chamfer": chamfer.history[-1] if chamfer and chamfer.history else None,  # trained codes, x1e-3
        "train_chamfer_history": chamfer.history if chamfer else [],
        "train_chamfer_queries": cfg.diagnose.queries if chamfer else None,
        "precision": resolve_precision(cfg.trainer.precision, cfg.trainer.accelerator),
        "processes": trainer.world_size, "device": str(trainer.strategy.root_device),
        "checkpoint": str(out / "checkpoints" / "final.ckpt"),
        "global_rank": trainer.global_rank,
    }
    if trainer.global_rank == 0:
        (out / "metrics.json").write_text(json.dumps({k: v for k, v in metrics.items() if k != "global_rank"}, indent=2))
    return metrics


def _where(m: dict) -> str:
    n = m.get("processes", 1)
    return f"{m.get('device', 'cpu')}" + (f", {n} processes" if n > 1 else "")


def format_metrics(m: dict) -> str:
    f, w = m["final_losses"], m.get("loss_weights", {})
    # each term as it enters the total (weight x raw value); a raw value only where the weight is not 1
    terms = ", ".join(f"{k} {w.get(k, 1.0) * v:.3g}" + (f" (raw {v:.4g} x {w[k]:g})" if w.get(k, 1.0) != 1.0 else "")
                      for k, v in f.items())
    def pct(v: float) -> str:
        return "-" if v != v else f"{v:.0%}"  # NaN: nothing inside (or nothing predicted inside)

    inside = ", ".join(f"{k} {pct(v)}" for k, v in m.get("final_inside_recall", {}).items()) or "-"
    prec = ", ".join(f"{k} {pct(v)}" for k, v in m.get("final_inside_precision", {}).items())
    bands = ", ".join(f"{k} {v:.4f}" for k, v in m.get("final_hand_l1_by_skin_distance", {}).items())
    tc = m.get("train_chamfer")
    extra = (f"; predicted inside that are inside: {prec}" if prec else "") + (f"\n  hand L1 by distance to the skin: {bands}" if bands else "")
    if tc:
        extra += (f"\n  train-row Chamfer (x1e-3, trained codes, {m.get('train_chamfer_queries')} queries): "
                  + ", ".join(f"{k[3:]} {v:.2f}" for k, v in tc.items() if k != "epoch"))
    resumed = (f" ({m['epochs_this_run']} in this run, resumed at epoch {m['resumed_from_epoch']})"
               if m.get("resumed_from_epoch") else "")
    return (f"trained {m['object']} ({m['scenes']} scenes, {len(m['hands'])} hands) for {m['epochs']} epochs{resumed} "
            f"in {m['seconds']:.0f} s ({m['points_per_second']:.0f} points/s, {m['precision']}, {_where(m)})\n"
            f"  final losses, weighted as summed into the total: {terms}\n"
            f"  inside samples predicted inside: {inside}{extra}\n  checkpoint: {m['checkpoint']}")
