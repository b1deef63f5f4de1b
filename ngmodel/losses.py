"""The training losses (pure tensor functions).

- :func:`clamped_l1`: DeepSDF's clamped L1 ``|clamp(f) - clamp(s)|`` (clamp to [-delta, delta]),
  except that the prediction is clamped only on the side where the target is clamped too.
- :func:`variable_margin_triplet`: the paper's triplet loss on latent codes whose margin is the
  contact-map distance gap ``m = ||phi_a - phi_n|| - ||phi_a - phi_p||`` (positive = the scene whose
  contact map is closer to the anchor's, so ``m >= 0`` always; ties are dropped).
- :func:`latent_prior`: the Gaussian prior ``||z||^2 / sigma^2`` on the codes.
- :func:`inside_recall`: not a loss; the share of inside samples predicted inside, logged because a
  thin hand can be fitted to a small L1 by an output that never turns negative.

Every function keeps its tensors on its inputs' device and has no Python branch on a tensor's
value, so a training step needs no device-to-host synchronisation, runs on any device (the tests
run it on ``meta``) and traces under ``torch.compile``.
"""

from __future__ import annotations

import torch


def clamped_l1_elements(pred: torch.Tensor, target: torch.Tensor, delta: float = 0.05,
                        clamp: str = "target_side") -> torch.Tensor:
    """The per-element terms of :func:`clamped_l1` (same shape as the inputs)."""
    t = target.clamp(-delta, delta)
    if clamp == "both":
        return (pred.clamp(-delta, delta) - t).abs()
    if clamp != "target_side":
        raise ValueError(f"loss.clamp={clamp!r}: use target_side or both")
    p = torch.where(target >= delta, pred.clamp(max=delta), torch.where(target <= -delta, pred.clamp(min=-delta), pred))
    return (p - t).abs()


def clamped_l1(pred: torch.Tensor, target: torch.Tensor, delta: float = 0.05, clamp: str = "target_side") -> torch.Tensor:
    """Mean clamped L1 over all elements (same shapes, normalised SDF units).

    ``clamp="both"`` is DeepSDF's and the paper's ``|clamp(pred) - clamp(target)|``. The default
    ``"target_side"`` differs only outside the band:

    Equal to DeepSDF's ``|clamp(pred) - clamp(target)|`` whenever ``|pred| <= delta``. Beyond the
    band, the prediction is clamped only on the side of a clamped target (``target >= delta``:
    ``min(pred, delta)``; ``target <= -delta``: ``max(pred, -delta)``), so a prediction that overshoots
    past ``delta`` for a near-surface target still gets a gradient back. With both sides clamped, an
    output that drifts to ``+delta`` everywhere (the median of mostly-far targets) stops learning.
    """
    return clamped_l1_elements(pred, target, delta, clamp).mean()


def masked_clamped_l1(pred: torch.Tensor, target: torch.Tensor, delta: float = 0.05,
                      clamp: str = "target_side") -> torch.Tensor:
    """:func:`clamped_l1` over the elements whose target is not NaN (unknown); 0 where none is known."""
    known = ~torch.isnan(target)
    err = clamped_l1_elements(pred, torch.nan_to_num(target), delta, clamp) * known
    return err.sum() / known.sum().clamp(min=1)


def inside_recall(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Share of the elements with ``target < 0`` whose ``pred < 0`` (NaN where none is inside)."""
    inside = target < 0
    return ((pred < 0) & inside).sum() / inside.sum()  # 0 / 0 = NaN


def inside_precision(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Share of the elements with ``pred < 0`` whose ``target < 0`` (NaN where none is predicted
    inside): low where the output is inside in places the surface is not (a blob)."""
    said = pred < 0
    return ((target < 0) & said).sum() / said.sum()


SKIN_BANDS = (("skin", 0.0, 0.0025), ("near", 0.0025, 0.025), ("far", 0.025, float("inf")))
"""Distance-to-surface bands (normalised units) of :func:`l1_by_band`: within the store's small noise
sigma of the surface, within its large one, and beyond."""


def l1_by_band(pred: torch.Tensor, target: torch.Tensor, delta: float = 0.05, clamp: str = "target_side",
               bands=SKIN_BANDS) -> dict[str, torch.Tensor]:
    """The clamped L1 of :func:`clamped_l1` split by the target's distance to the surface ``|target|``:
    ``{band name: mean over the elements in the band}`` (NaN for an empty band)."""
    err = clamped_l1_elements(pred, target, delta, clamp)
    d = target.abs()
    out = {}
    for name, lo, hi in bands:
        m = (d >= lo) & (d < hi)
        out[name] = (err * m).sum() / m.sum()
    return out


def sample_triplets(n: int, k: int, generator: torch.Generator | None = None,
                    device: torch.device | None = None) -> torch.Tensor:
    """(k, 3) random index triplets (anchor, i, j) of three distinct items among ``n`` (n >= 3)."""
    if n < 3:
        raise ValueError(f"triplets need at least 3 scenes in a batch, got {n}")
    a = torch.randint(n, (k,), generator=generator, device=device)
    i = (a + 1 + torch.randint(n - 1, (k,), generator=generator, device=device)) % n
    # j differs from a and i: draw among the n - 2 others
    j = torch.randint(n - 2, (k,), generator=generator, device=device)
    lo, hi = torch.minimum(a, i), torch.maximum(a, i)
    j = j + (j >= lo).long()
    j = j + (j >= hi).long()
    return torch.stack([a, i, j], dim=1)


def variable_margin_triplet(z: torch.Tensor, phi: torch.Tensor, triplets: torch.Tensor,
                            margin_scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Triplet loss with the contact-map margin; returns (loss, margins (k,), 0 for the dropped ties).

    ``z`` (B, d) latent codes, ``phi`` (B, P) contact maps, ``triplets`` (k, 3) indices (a, i, j).
    For each triplet, the positive ``p`` is whichever of i, j has the contact map closer to the
    anchor's (L2), ``n`` the other; ``m = (||phi_a - phi_n|| - ||phi_a - phi_p||) * margin_scale``
    is therefore >= 0; triplets with m == 0 (equal distances) carry no order and are dropped.
    Loss = mean over the kept triplets of ``relu(||z_a - z_p|| - ||z_a - z_n|| + m)``.
    """
    a, i, j = triplets.unbind(1)
    phi = phi.float()
    d_ai = (phi[a] - phi[i]).norm(dim=1)
    d_aj = (phi[a] - phi[j]).norm(dim=1)
    i_closer = d_ai <= d_aj
    p = torch.where(i_closer, i, j)
    n = torch.where(i_closer, j, i)
    margin = (torch.maximum(d_ai, d_aj) - torch.minimum(d_ai, d_aj)) * margin_scale
    keep = (margin > 0).float()
    zf = z.float()
    loss = torch.relu((zf[a] - zf[p]).norm(dim=1) - (zf[a] - zf[n]).norm(dim=1) + margin)
    # mean over the kept triplets; 0 (still differentiable) where every triplet is a tie
    return (loss * keep).sum() / keep.sum().clamp(min=1.0), margin


def latent_prior(z: torch.Tensor, sigma: float) -> torch.Tensor:
    """Mean over codes of ``||z||^2 / sigma^2`` (the negative log of N(0, sigma^2 I), up to a constant)."""
    return z.float().pow(2).sum(dim=1).mean() / sigma**2
