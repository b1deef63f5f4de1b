"""Evaluation metrics (pure functions on arrays; units in the names).

- :func:`chamfer_paper`: the paper's Chamfer distance (DeepSDF convention): mean squared
  nearest-neighbour distance from A to B plus from B to A, in the clouds' units (normalised).
- :func:`chamfer_l1`: mean nearest-neighbour distance, averaged over both directions, in the clouds'
  units (multiply by the scale for metres; the surface protocol reports millimetres).
- :func:`latent_gap`: how far inferred codes land from the training codes.
- :func:`retrieval`: Near Z / Near GT / Far Z / Far GT at K = 1, 3, 5, 10 and the rank
  correlation between latent and contact-map distances.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _nn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return cKDTree(b).query(a, k=1, workers=-1)[0]


def chamfer_paper(a: np.ndarray, b: np.ndarray) -> float:
    """mean_a min_b |a - b|^2 + mean_b min_a |a - b|^2 (inf when a cloud is empty)."""
    if len(a) == 0 or len(b) == 0:
        return float("inf")
    return float(np.mean(_nn(a, b) ** 2) + np.mean(_nn(b, a) ** 2))


def chamfer_l1(a: np.ndarray, b: np.ndarray) -> float:
    """(mean_a min_b |a - b| + mean_b min_a |a - b|) / 2 (inf when a cloud is empty)."""
    if len(a) == 0 or len(b) == 0:
        return float("inf")
    return float(0.5 * (np.mean(_nn(a, b)) + np.mean(_nn(b, a))))


def l1_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) L1 distances between rows."""
    return np.abs(a[:, None, :] - b[None, :, :]).sum(-1)


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    from scipy.stats import spearmanr

    r = spearmanr(np.ravel(x), np.ravel(y)).statistic
    return float(r)


def latent_gap(z_query: np.ndarray, z_bank: np.ndarray) -> dict:
    """Where inferred codes land beside the training codes: the median L1 distance from a query to
    its nearest bank code, the same for each bank code to its nearest other bank code (leave one
    out), their ratio, and the median L2 norms. A ratio well above 1 means inference puts codes off
    the training codes' manifold, where the triplet loss never shaped the latent space, so retrieval
    from those codes falls below the training set's own leave-one-out retrieval."""
    dq = l1_distances(z_query, z_bank).min(axis=1) if len(z_query) and len(z_bank) else np.array([np.nan])
    db = l1_distances(z_bank, z_bank) + np.diag(np.full(len(z_bank), np.inf))
    db = db.min(axis=1) if len(z_bank) > 1 else np.array([np.nan])
    q, b = float(np.median(dq)), float(np.median(db))
    return {"query_to_bank_l1": q, "bank_loo_l1": b, "ratio": q / b if b > 0 else float("nan"),
            "query_norm": float(np.median(np.linalg.norm(z_query, axis=1))) if len(z_query) else float("nan"),
            "bank_norm": float(np.median(np.linalg.norm(z_bank, axis=1))) if len(z_bank) else float("nan")}


def retrieval(z_query: np.ndarray, z_bank: np.ndarray, phi_query: np.ndarray, phi_bank: np.ndarray,
              ks=(1, 3, 5, 10), mask: np.ndarray | None = None) -> dict:
    """Grasp retrieval scores of queries against a bank (e.g. test against training grasps).

    Distances are L1, latent and contact map separately; contact-map distances are normalised to
    [0, 1] by their maximum over the whole (query x bank) matrix, and similarity = 1 - that. For each
    query: Near Z@K = mean similarity of the K bank grasps nearest in latent space, Near GT@K = of the
    K nearest in contact-map space (the oracle), Far Z@K / Far GT@K = of the K farthest. ``mask``
    (Q, B) bool restricts each query's candidates (e.g. other hands only). Returns means over the
    queries, plus ``spearman``: the rank correlation of latent vs contact-map distances.
    """
    dz = l1_distances(z_query, z_bank)
    dphi = l1_distances(phi_query, phi_bank)
    sim = 1.0 - dphi / max(dphi.max(), 1e-12)
    m = np.ones_like(dz, bool) if mask is None else np.asarray(mask, bool)
    out: dict = {}
    for k in ks:
        rows = {"near_z": [], "near_gt": [], "far_z": [], "far_gt": []}
        for q in range(len(dz)):
            cand = np.flatnonzero(m[q])
            if len(cand) == 0:
                continue
            kk = min(k, len(cand))
            oz = cand[np.argsort(dz[q, cand], kind="stable")]
            og = cand[np.argsort(dphi[q, cand], kind="stable")]
            rows["near_z"].append(sim[q, oz[:kk]].mean())
            rows["near_gt"].append(sim[q, og[:kk]].mean())
            rows["far_z"].append(sim[q, oz[-kk:]].mean())
            rows["far_gt"].append(sim[q, og[-kk:]].mean())
        out[k] = {name: float(np.mean(v)) if v else float("nan") for name, v in rows.items()}
    sel = m.ravel()
    out["spearman"] = spearman(dz.ravel()[sel], dphi.ravel()[sel]) if sel.sum() > 2 else float("nan")
    return out


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> dict:
    """McNemar's exact test on paired binary outcomes (the same trials under two methods).

    ``a``, ``b``: (T,) bool, success of method A and of method B on trial t. Only discordant trials
    count: ``a_only`` (A succeeded, B failed) and ``b_only``; under the null hypothesis that both
    methods succeed equally often, ``b_only`` ~ Binomial(a_only + b_only, 1/2). Returns the two
    counts and the two-sided exact p-value, min(1, 2 * P[X <= min(a_only, b_only)]) (1.0 with no
    discordant trial).
    """
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"mcnemar_exact: paired outcomes of shapes {a.shape} and {b.shape}")
    a_only, b_only = int((a & ~b).sum()), int((~a & b).sum())
    return {"a_only": a_only, "b_only": b_only, "p_value": mcnemar_p(a_only, b_only)}


def mcnemar_p(a_only: int, b_only: int) -> float:
    """The two-sided exact McNemar p-value of two discordant counts (see :func:`mcnemar_exact`)."""
    from math import comb

    n = a_only + b_only
    tail = sum(comb(n, k) for k in range(min(a_only, b_only) + 1)) / 2**n if n else 1.0
    return float(min(1.0, 2 * tail))


def contact_precision_recall(pred_m: np.ndarray, true_m: np.ndarray, radius_m: float) -> tuple[float, float]:
    """Precision and recall of a predicted set of contact points against a true one, within a
    distance: precision, the share of predicted points within ``radius_m`` of a true one; recall,
    the share of true points within ``radius_m`` of a predicted one. (P, 3) and (T, 3) points in
    metres. An empty prediction has precision NaN (nothing claimed) and recall 0; an empty truth
    recall NaN and precision 0 (every claim is wrong)."""
    pred_m, true_m = np.asarray(pred_m, float).reshape(-1, 3), np.asarray(true_m, float).reshape(-1, 3)
    if len(pred_m) == 0 or len(true_m) == 0:
        return (float("nan") if len(pred_m) == 0 else 0.0), (float("nan") if len(true_m) == 0 else 0.0)
    from scipy.spatial import cKDTree

    precision = float(np.mean(cKDTree(true_m).query(pred_m, k=1)[0] <= radius_m))
    recall = float(np.mean(cKDTree(pred_m).query(true_m, k=1)[0] <= radius_m))
    return precision, recall
