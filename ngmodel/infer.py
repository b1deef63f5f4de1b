"""Latent inference for unseen grasps: MAP optimisation of z with the decoder frozen.

:func:`infer_latents` optimises the codes of T scenes at once (batched), with the training loss's
clamp and prior: each iteration draws ``samples`` SDF samples per scene (half inside, half outside
when the input is ordered that way), Adam at ``lr``, x0.1 every ``decay_at`` of the iterations.
The defaults are the paper's protocol as the authors ran it: a random start z ~ N(0, sigma^2),
800 iterations, lr 5e-3 with x0.1 at iteration 400, 8,000 samples per iteration. ``init="train"``
(start from the training code whose decoded SDFs fit the scene's samples best) is a named
ablation, not the paper: with it, retrieval measures nearest-neighbour search by SDF fit as much as
the learned metric (docs/training.md). Targets may be NaN (unknown, e.g. the hand SDF of a sample
made from an object point) and are then ignored.

Inference runs on the module's device (the samples are moved there); the random draws come from a
seeded CPU generator, so a GPU and a CPU see the same samples and the same start.

:func:`sdf_samples_from_cloud`: SDF samples from a labelled point cloud with normals, DeepSDF's way
(points stepped along the normal by +-eps have SDF +-eps to their own surface).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch

from ngmodel.losses import masked_clamped_l1
from ngmodel.module import NeuralGrasps
from ngmodel.speed import autocast_bf16, tune_allocator

log = logging.getLogger(__name__)


@dataclass
class InferConf:
    """``infer.*``"""

    iterations: int = 800  # the paper's
    lr: float = 5e-3  # the authors'
    samples: int = 8000  # per scene per iteration (the authors'); fewer is a named speed option
    decay_at: float = 0.5  # lr x0.1 every this fraction of the iterations (the authors': once, at 400)
    init: str = "random"  # random: z ~ N(0, sigma^2) (the paper); train: the best-fitting training code
    # (an ablation: a multi-start over the training codes by SDF fit)
    init_samples: int = 1024  # per scene, for scoring the training codes (init=train only)
    bf16: bool | None = None  # autocast the decoder to bf16 (None: where the device computes it natively,
    # ngmodel.speed.native_bf16: AMX or AVX512-BF16 CPUs, bf16 GPUs; fp32 elsewhere, where bf16 is emulated)
    seed: int = 0
    progress: bool = True  # a progress bar over the iterations (stderr), where stderr is a terminal

    def check(self, prefix: str = "infer") -> InferConf:
        """Refuse settings no inference runs with (one line naming ``infer.KEY``), before any work."""
        from ngmodel.errors import require, require_number

        require_number(f"{prefix}.iterations", self.iterations, 0, whole=True)
        require_number(f"{prefix}.lr", self.lr, 0, low_open=True)
        require_number(f"{prefix}.samples", self.samples, 1, whole=True)
        require_number(f"{prefix}.decay_at", self.decay_at, 0, low_open=True)
        require_number(f"{prefix}.init_samples", self.init_samples, 1, whole=True)
        require_number(f"{prefix}.seed", self.seed, 0, whole=True)
        require(self.init in ("random", "train"), f"{prefix}.init", self.init, "expected 'random' or 'train'")
        return self


@torch.no_grad()
def best_training_codes(module: NeuralGrasps, xyz: torch.Tensor, sdf: torch.Tensor, samples: int,
                        generator: torch.Generator, bf16: bool | None = None) -> torch.Tensor:
    """(T, d): for each scene, the training code whose decoded object and hand SDFs have the lowest
    clamped L1 on ``samples`` of the scene's SDF samples (the same samples for every code)."""
    codes = module.codes.weight.detach().float()
    dev = codes.device
    xyz, sdf = xyz.to(dev), sdf.to(dev)
    lossc = module.c.loss
    T, N, _ = xyz.shape
    pick = torch.randint(N, (T, min(samples, N)), generator=generator).to(dev)
    best = []
    w = torch.tensor([lossc.weight_object, lossc.weight_hand], device=dev)
    for t in range(T):
        x = xyz[t, pick[t]]  # (n, 3)
        y = sdf[t, pick[t]]  # (n, 2)
        ok = ~torch.isnan(y)
        scores = []
        for s in range(0, len(codes), 64):
            zc = codes[s:s + 64]
            with autocast_bf16(device_type=x.device.type, flag=bf16):
                pred = module(zc, x[None].expand(len(zc), -1, -1)).float()  # (c, n, 2)
            err = (pred.clamp(-lossc.delta, lossc.delta) - torch.nan_to_num(y).clamp(-lossc.delta, lossc.delta)).abs()
            scores.append((err * ok * w).sum((1, 2)))
        best.append(torch.cat(scores).argmin())
    return codes[torch.stack(best)] if best else codes[:0]


def _value(t: torch.Tensor) -> float:
    """A scalar tensor as a float (NaN for a ``meta`` tensor, which has no value)."""
    return float("nan") if t.device.type == "meta" else float(t.detach())


def infer_latents(module: NeuralGrasps, xyz: torch.Tensor, sdf: torch.Tensor, conf: InferConf | None = None,
                  balanced: bool = True) -> tuple[torch.Tensor, dict]:
    """Codes (T, d) for scenes with SDF samples ``xyz`` (T, N, 3) and ``sdf`` (T, N, 2), on the
    module's device (the samples are moved there).

    Returns the codes and a record (final loss terms, losses every 50 iterations).
    """
    c = conf or InferConf()
    dev = module.codes.weight.device
    if dev.type == "cpu":
        tune_allocator()
    module.eval()
    for p in module.decoder.parameters():
        p.requires_grad_(False)
    xyz, sdf = xyz.to(dev), sdf.to(dev)
    T, N, _ = xyz.shape
    g = torch.Generator().manual_seed(c.seed)
    sigma = module.c.latent.sigma
    if c.init == "random":
        z0 = (torch.randn(T, module.c.latent.dim, generator=g) * sigma).to(dev)
    elif c.init == "train":
        z0 = best_training_codes(module, xyz, sdf, c.init_samples, g, c.bf16)
    else:
        raise ValueError(f"infer.init={c.init!r}: expected 'random' or 'train'")
    z = torch.nn.Parameter(z0.clone())
    opt = torch.optim.Adam([z], lr=c.lr)
    decay = max(1, int(c.iterations * c.decay_at))
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=decay, gamma=0.1)
    lossc = module.c.loss
    n = min(c.samples, N)
    history = []
    terms = {}
    import sys

    from tqdm import tqdm

    bar = tqdm(total=c.iterations, desc=f"inference ({T} scenes)", unit="it", leave=False,
               disable=not (c.progress and sys.stderr.isatty()))
    for it in range(c.iterations):
        bar.update(1)
        if balanced and N % 2 == 0:
            half = N // 2
            k = n // 2
            pick = torch.cat([torch.randint(half, (T, k), generator=g), half + torch.randint(half, (T, k), generator=g)], 1)
        else:
            pick = torch.randint(N, (T, n), generator=g)
        pick = pick.to(dev, non_blocking=True)
        x = torch.gather(xyz, 1, pick[..., None].expand(-1, -1, 3))
        y = torch.gather(sdf, 1, pick[..., None].expand(-1, -1, 2))
        with autocast_bf16(device_type=x.device.type, flag=c.bf16):
            pred = module(z, x).float()
        lo = masked_clamped_l1(pred[..., 0], y[..., 0], lossc.delta, lossc.clamp)
        lh = masked_clamped_l1(pred[..., 1], y[..., 1], lossc.delta, lossc.clamp)
        prior = z.pow(2).sum(1).mean() / sigma**2
        loss = lossc.weight_object * lo + lossc.weight_hand * lh + lossc.prior_weight * prior
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if it % 50 == 0 or it == c.iterations - 1:  # values read here only: no synchronisation per iteration
            history.append({"iteration": it, "sdf_object": _value(lo), "sdf_hand": _value(lh), "total": _value(loss)})
            terms = {"sdf_object": _value(lo), "sdf_hand": _value(lh), "prior": _value(prior), "total": _value(loss)}
    bar.close()
    for p in module.decoder.parameters():
        p.requires_grad_(True)
    return z.detach(), {"final": terms, "history": history}


def sdf_samples_from_cloud(points: torch.Tensor, normals: torch.Tensor, labels: torch.Tensor,
                           eps: tuple[float, ...] = (0.005, 0.02), generator: torch.Generator | None = None
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """SDF samples (M, 3), (M, 2) from a cloud (normalised units) of object (label 0) and hand (> 0).

    Each point gives itself (SDF 0) and ``p +- e n`` for each ``e`` in ``eps`` (SDF ``+-e``) for
    the surface it belongs to; the other surface's value is unknown (NaN). The samples are
    returned unordered (use ``balanced=False`` in :func:`infer_latents`).
    """
    if len(points) < 10:
        from ngmodel.errors import NgModelError

        raise NgModelError(f"point cloud has {len(points)} points; at least 10 are needed to infer a latent code")
    xs, vs = [points], [torch.zeros(len(points))]
    for e in eps:
        for s in (1.0, -1.0):
            xs.append(points + s * e * normals)
            vs.append(torch.full((len(points),), s * e))
    x = torch.cat(xs)
    v = torch.cat(vs)
    lab = labels.repeat(1 + 2 * len(eps))
    sdf = torch.full((len(x), 2), float("nan"))
    sdf[lab == 0, 0] = v[lab == 0]
    sdf[lab > 0, 1] = v[lab > 0]
    return x, sdf
