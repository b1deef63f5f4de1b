"""The LightningModule: latent codes + decoder, the three loss terms, optimisers, logging.

Device- and DDP-correct: a step creates its tensors on the batch's device, and under DDP each
process decodes only its slice of the batch (``ngmodel.data.EpochBatches``) while the triplet and
prior terms, which need the whole batch's codes and are cheap, are computed on every process from
its replica of the code table. DDP averages the gradients, so the step is the whole batch's step.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import lightning as L
import torch
from torch import nn

from ngmodel.losses import (
    clamped_l1,
    inside_precision,
    inside_recall,
    l1_by_band,
    latent_prior,
    sample_triplets,
    variable_margin_triplet,
)
from ngmodel.model import Decoder, DecoderConf
from ngmodel.speed import to_device

log = logging.getLogger(__name__)


@dataclass
class LatentConf:
    """``latent.*``: one code per training scene, initialised N(0, sigma^2)."""

    dim: int = 128
    sigma: float = 0.01
    max_norm: float | None = None  # the authors' code: 1.0


@dataclass
class LossConf:
    """``loss.*``. Total = w_o L1_o + w_h L1_h + w_t triplet + w_p prior.

    The defaults are the paper's (appendix B): weights 1.0 on both SDF terms and the triplet loss,
    delta 0.05 with DeepSDF's clamp, the raw L2 contact-map margin, and the prior (1 / sigma^2)
    sum_i ||z_i||^2 beside SDF terms summed over a scene's M = 20,000 samples, i.e. weight 1 / M on
    ``mean_b ||z_b||^2 / sigma^2`` beside our per-sample means. The CPU experiments name their
    deviations (docs/training.md, "Deviations").
    """

    delta: float = 0.05  # clamp of the L1 terms (normalised units)
    clamp: str = "both"  # both: DeepSDF's and the paper's; target_side: the prediction is clamped only
    # where its target is (a hand output stuck beyond +delta keeps a gradient)
    weight_object: float = 1.0
    weight_hand: float = 1.0
    triplet_weight: float = 1.0
    triplets: int = 64  # random triplets per batch (0: no triplet loss); the paper: "a fixed number"
    margin_scale: float | None = 1.0  # on the contact-map L2 distances of the margin; None: 1 / sqrt(P)
    # (root-mean-square per-point differences, margins in [0, 1])
    prior_weight: float = 5e-5  # 1 / 20,000; DeepSDF's 1e-4 ||z||^2 per sample is 1e-8 at sigma 0.01


@dataclass
class OptimConf:
    """``optim.*``: Adam with separate learning rates, step schedule (x gamma every step_epochs)."""

    lr_decoder: float = 5e-4
    lr_codes: float = 1e-3
    step_epochs: int = 500
    gamma: float = 0.5


@dataclass
class ModuleConf:
    model: DecoderConf = field(default_factory=DecoderConf)
    latent: LatentConf = field(default_factory=LatentConf)
    loss: LossConf = field(default_factory=LossConf)
    optim: OptimConf = field(default_factory=OptimConf)


DIAGNOSTICS = {"inside_": "inside", "precision_": "precision", "handl1_": "hand_l1"}
"""Prefixes of the ``loss_terms`` entries that are diagnostics, not losses, and their groups:
``inside_*`` the share of inside samples predicted inside (recall), ``precision_*`` the share of
samples predicted inside that are inside, ``handl1_*`` the hand's L1 by the sample's distance to the
hand's skin (``ngmodel.losses.SKIN_BANDS``)."""


def split_terms(terms: dict) -> tuple[dict, dict]:
    """``loss_terms``-style entries split into the losses and the diagnostics by group:
    ``({"sdf_object": ..}, {"inside": {"object": .., "hand": ..}, "precision": {..}, "hand_l1": {..}})``."""
    losses, diag = {}, {}
    for k, v in terms.items():
        prefix = next((p for p in DIAGNOSTICS if k.startswith(p)), None)
        if prefix is None:
            losses[k] = v
        else:
            diag.setdefault(DIAGNOSTICS[prefix], {})[k[len(prefix):]] = v
    return losses, diag


class NeuralGrasps(L.LightningModule):
    """Auto-decoder over ``num_scenes`` grasp scenes; ``labels`` name them (``hand/index``)."""

    def __init__(self, conf: dict, num_scenes: int, labels: list[str] | None = None, seed: int = 0, **meta):
        """``meta``: what the checkpoint should remember (object, hands, dataset, dataset_build_key)."""
        super().__init__()
        self.save_hyperparameters()
        c = ModuleConf(model=DecoderConf(**conf["model"]), latent=LatentConf(**conf["latent"]),
                       loss=LossConf(**conf["loss"]), optim=OptimConf(**conf["optim"]))
        if c.loss.clamp not in ("target_side", "both"):
            from ngmodel.errors import NgModelError

            raise NgModelError(f"loss.clamp={c.loss.clamp!r}: use target_side or both")
        if c.model.latent_dim != c.latent.dim:
            c.model.latent_dim = c.latent.dim
        self.c = c
        self.decoder = Decoder(c.model)
        self.codes = nn.Embedding(num_scenes, c.latent.dim, max_norm=c.latent.max_norm)
        with torch.no_grad():
            g = torch.Generator().manual_seed(seed)
            self.codes.weight.copy_(torch.randn(num_scenes, c.latent.dim, generator=g) * c.latent.sigma)
        self.labels = labels or [str(i) for i in range(num_scenes)]
        self.seed = seed
        self._epoch_terms: dict[str, list[float]] = {}
        self.last_epoch_terms: dict[str, float] = {}

    def forward(self, z: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        """(B, n, 2) SDF predictions for codes (B, d) at points (B, n, 3)."""
        B, n, _ = xyz.shape
        return self.decoder(torch.cat([z[:, None, :].expand(B, n, z.shape[1]), xyz], dim=-1))

    def loss_terms(self, batch: dict) -> dict[str, torch.Tensor]:
        """The loss terms of one batch (``ngmodel.data.EpochBatches``' layout; ``local`` and ``weight``
        may be absent: the whole batch is this process's). ``sdf_*`` are this process's means; ``total``
        carries its DDP weight."""
        c = self.c.loss
        z_all = self.codes(batch["scene"])  # (B, d): every process's scenes
        z = z_all[batch["local"]] if "local" in batch else z_all
        weight = batch.get("weight", 1.0)
        pred = self(z, batch["xyz"]).float()
        sdf = batch["sdf"]
        terms = {"sdf_object": clamped_l1(pred[..., 0], sdf[..., 0], c.delta, c.clamp),
                 "sdf_hand": clamped_l1(pred[..., 1], sdf[..., 1], c.delta, c.clamp)}
        if c.triplets > 0 and len(z_all) >= 3:
            # the same triplets on every process (seeded by the step), drawn on the CPU, used on the codes' device
            g = torch.Generator().manual_seed(self.seed * 7919 + self.global_step)
            trip = to_device(sample_triplets(len(z_all), c.triplets, g), z_all.device)
            scale = c.margin_scale if c.margin_scale is not None else batch["contact"].shape[1] ** -0.5
            terms["triplet"], _ = variable_margin_triplet(z_all, batch["contact"], trip, scale)
        else:
            terms["triplet"] = torch.zeros((), device=z_all.device)
        terms["prior"] = latent_prior(z_all, self.c.latent.sigma)
        with torch.no_grad():
            for ch, name in ((0, "object"), (1, "hand")):
                terms["inside_" + name] = inside_recall(pred[..., ch], sdf[..., ch])
                terms["precision_" + name] = inside_precision(pred[..., ch], sdf[..., ch])
            for band, v in l1_by_band(pred[..., 1], sdf[..., 1], c.delta, c.clamp).items():
                terms["handl1_" + band] = v
        terms["total"] = (weight * (c.weight_object * terms["sdf_object"] + c.weight_hand * terms["sdf_hand"])
                          + c.triplet_weight * terms["triplet"] + c.prior_weight * terms["prior"])
        return terms

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        terms = self.loss_terms(batch)
        B = len(batch["scene"])
        losses, diag = split_terms(terms)
        for group, items in (("loss", losses), *diag.items()):
            for k, v in items.items():
                self.log(f"{group}/{k}", v.detach(), on_step=True, on_epoch=True, batch_size=B,
                         prog_bar=f"{group}/{k}" in ("loss/total", "loss/sdf_object", "loss/sdf_hand", "inside/hand"))
        for k, v in terms.items():  # kept on the device: no host synchronisation per step
            self._epoch_terms.setdefault(k, []).append(v.detach().float())
        return terms["total"]

    def on_train_epoch_start(self) -> None:
        # dropout's random stream from (seed, epoch, rank): a run resumed at an epoch boundary draws
        # what the uninterrupted run drew, and the processes of a DDP run draw different masks
        from ngmodel.data import mixed_seed

        torch.manual_seed(mixed_seed(self.seed, self.current_epoch, self.global_rank, 0xD0))

    def on_train_epoch_end(self) -> None:
        keys = [k for k, v in self._epoch_terms.items() if v]
        if keys:  # NaN-aware means over the epoch's steps of every process (NaN: no value anywhere)
            vals = [torch.stack(self._epoch_terms[k]) for k in keys]
            sums = torch.stack([v.nansum() for v in vals])
            counts = torch.stack([(~v.isnan()).sum().float() for v in vals])
            if self.trainer.world_size > 1:
                sums = self.trainer.strategy.reduce(sums, reduce_op="sum")
                counts = self.trainer.strategy.reduce(counts, reduce_op="sum")
            self.last_epoch_terms = dict(zip(keys, (sums / counts).tolist(), strict=True))
        self._epoch_terms = {}
        for i, opt in enumerate(self.trainer.optimizers[0].param_groups):
            self.log(f"lr/{'decoder' if i == 0 else 'codes'}", opt["lr"], on_epoch=True)

    def configure_optimizers(self):
        o = self.c.optim
        opt = torch.optim.Adam([{"params": self.decoder.parameters(), "lr": o.lr_decoder},
                                {"params": self.codes.parameters(), "lr": o.lr_codes}])
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(1, o.step_epochs), gamma=o.gamma)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["last_epoch_terms"] = self.last_epoch_terms

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self.last_epoch_terms = checkpoint.get("last_epoch_terms", {})

    def on_train_end(self) -> None:
        exp = getattr(self.logger, "experiment", None)
        if exp is not None and hasattr(exp, "add_embedding"):
            meta = [lab.split("/") for lab in self.labels]
            exp.add_embedding(self.codes.weight.detach().float().cpu(), metadata=meta,
                              metadata_header=["hand", "grasp"], tag="latent_codes", global_step=self.global_step)

