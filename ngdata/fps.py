"""Farthest-point sampling of point sets and farthest-point selection of diverse grasps.

- :func:`farthest_point_sampling`: exact farthest-point sampling of a point set (N, D), a pure
  numpy function (squared Euclidean distances in float32, ties to the last index), used for the
  object point sets of :mod:`ngdata.contact` and for ``metric="position"`` below.
- :func:`farthest_point_selection`: ``k`` diverse grasps. ``metric="position"`` reproduces the paper
  (FPS on the hand-base translation only, first pick index 0). ``metric="pose"`` (default) uses
  ``d = |t_a - t_b| + w_rot * angle(R_a, R_b) + w_joint * |q_a - q_b| / sqrt(dof)`` with
  translations in metres, angles in radians and joints normalised by their ranges.
"""

from __future__ import annotations

import operator

import numpy as np


def _integer(value, name: str) -> int:
    """``value`` as a Python int (any integer type, numpy's included; not bool), else a ValueError."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None


def farthest_point_sampling(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Indices (k,) int64 of ``k`` farthest-point samples of ``points`` (N, D), first ``start``.

    Each next index is the point whose distance to its nearest already-picked point is the
    largest. Units: any (distances are only compared). The arithmetic is that of the usual exact
    FPS (``fpsample.fps_sampling`` 1.0.2, which this replaces index for index): the points are
    cast to float32; the squared distance to the last pick is summed in float32 over the
    coordinates in order, ``((dx0*dx0 + dx1*dx1) + dx2*dx2) + ...``; a running (N,) minimum is
    kept; of equal maxima the *last* index wins.

    The one difference: once every point coincides with a picked one (all running minima 0, which
    needs ``k`` above the number of distinct points), fpsample picks index N - 1 again and again;
    here the last index not yet picked is taken, so the result is always ``k`` distinct indices
    (all N, in selection order, for ``k == N``).

    Cost: O(N k D) time, a few (N,) float32 arrays of memory.

    Raises ValueError (naming the argument) for ``points`` not (N, D) with D >= 1, not numeric or
    not finite (after the float32 cast), for ``k`` not an integer in [0, N] and for ``start`` not
    an integer in [0, N) (when ``k >= 1``). ``k == 0`` gives an empty array.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 1:
        raise ValueError(f"points must be an (N, D) array with D >= 1, got shape {pts.shape}")
    if not (np.issubdtype(pts.dtype, np.number) or pts.dtype == bool) or np.iscomplexobj(pts):
        raise ValueError(f"points must be a real numeric array, got dtype {pts.dtype}")
    N, D = pts.shape
    k = _integer(k, "k")
    start = _integer(start, "start")
    if not 0 <= k <= N:
        raise ValueError(f"k must be in [0, N] = [0, {N}] (the number of points), got {k}")
    if k == 0:
        return np.zeros(0, np.int64)
    if not 0 <= start < N:
        raise ValueError(f"start must be in [0, N) = [0, {N}), got {start}")
    # Coordinates as D contiguous float32 rows, points in reverse order: np.argmax's first maximum
    # is then the last maximum in the caller's order (fpsample's tie rule), with no per-step flip.
    with np.errstate(over="ignore", invalid="ignore"):  # out-of-range values are refused just below
        cols = np.ascontiguousarray(pts[::-1].T, dtype=np.float32)  # (D, N); column r is point N-1-r
    if not np.isfinite(cols).all():
        raise ValueError("points must be finite (as float32)")
    out = np.empty(k, np.int64)
    out[0] = start
    dmin = np.full(N, np.inf, np.float32)  # squared distance to the nearest pick, reversed order
    acc = np.empty(N, np.float32)
    tmp = np.empty(N, np.float32)
    taken = np.zeros(N, bool)  # reversed order; read only when every point coincides with a pick
    x0, rest = cols[0], list(cols[1:])  # (N,) float32 rows, looked up once
    sub, mul, add, minimum, argmax = np.subtract, np.multiply, np.add, np.minimum, dmin.argmax
    r = N - 1 - start
    # At a few hundred points the per-step cost is numpy's call overhead (about 9 calls), hence
    # the hoisted lookups; every operation writes into a preallocated (N,) float32 buffer.
    with np.errstate(over="ignore"):  # squares past float32's range are inf, as in fpsample
        for s in range(1, k):
            taken[r] = True
            sub(x0, x0[r], out=acc)  # x0[r]: a float32 scalar, so the math stays float32
            mul(acc, acc, out=acc)
            for x in rest:
                sub(x, x[r], out=tmp)
                mul(tmp, tmp, out=tmp)
                add(acc, tmp, out=acc)
            minimum(dmin, acc, out=dmin)
            r = argmax()
            if not dmin[r] > 0:  # every point is at a pick: the last one not yet picked
                r = taken.argmin()
            out[s] = N - 1 - r
    return out


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians) between rotations Ra (N, 3, 3) and Rb (3, 3)."""
    cos = (np.einsum("nij,ij->n", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def pose_distance(T: np.ndarray, q_norm: np.ndarray, i: int, w_rot: float, w_joint: float) -> np.ndarray:
    """Distance (N,) from grasp ``i`` to every grasp."""
    d = np.linalg.norm(T[:, :3, 3] - T[i, :3, 3], axis=1)
    if w_rot:
        d = d + w_rot * rotation_angle(T[:, :3, :3], T[i, :3, :3])
    if w_joint and q_norm.shape[1]:
        d = d + w_joint * np.linalg.norm(q_norm - q_norm[i], axis=1) / np.sqrt(q_norm.shape[1])
    return d


def farthest_point_selection(T: np.ndarray, q: np.ndarray, k: int, metric: str = "pose",
                             lower=None, upper=None, w_rot: float = 0.05, w_joint: float = 0.05,
                             start: int = 0, preferred: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``k`` diverse grasps among N (T (N, 4, 4) object frame, q (N, dof)).

    ``preferred`` (N,) bool, or (N,) int tiers (0 first): farthest-point picks come from the
    preferred grasps (the lowest tier) while any are left, starting at the first of them, then from
    the next tier, and so on, every pick still the farthest from all picked so far. Returns all N
    indices (in selection order) when ``k >= N``.
    """
    N = len(T)
    if N == 0 or k <= 0:
        return np.zeros(0, dtype=np.int64)
    k = min(k, N)
    tier = None
    if preferred is not None:
        preferred = np.asarray(preferred)
        if preferred.shape != (N,):
            raise ValueError(f"preferred has shape {preferred.shape}, expected ({N},)")
        tier = (~preferred).astype(np.int64) if preferred.dtype == bool else preferred.astype(np.int64)
        if (tier == tier[0]).all():
            tier = None
        else:
            start = int(np.flatnonzero(tier == tier.min())[0])
            if metric == "position":  # the same translation-only distance, with the preference
                metric, w_rot, w_joint = "pose", 0.0, 0.0
    if metric == "position":
        return farthest_point_sampling(np.asarray(T)[:, :3, 3], k, start=start)
    if metric != "pose":
        raise ValueError(f"metric must be 'pose' or 'position', got {metric!r}")
    q = np.asarray(q, float)
    lo = q.min(axis=0) if lower is None else np.asarray(lower, float)
    hi = q.max(axis=0) if upper is None else np.asarray(upper, float)
    q_norm = (q - lo) / np.where(hi - lo > 0, hi - lo, 1.0)
    chosen = [start]
    dist = pose_distance(T, q_norm, start, w_rot, w_joint)
    if tier is None:
        tier = np.zeros(N, np.int64)
    left = np.ones(N, bool)
    left[start] = False
    for _ in range(k - 1):  # the farthest of the best tier with grasps left
        nxt = int(np.argmax(np.where(left & (tier == tier[left].min()), dist, -np.inf)))
        left[nxt] = False
        chosen.append(nxt)
        dist = np.minimum(dist, pose_distance(T, q_norm, nxt, w_rot, w_joint))
    return np.asarray(chosen, dtype=np.int64)
