"""Farthest-point selection of diverse grasps.

``metric="position"`` reproduces the paper (FPS on the hand-base translation only, first pick
index 0) with the ``fpsample`` library. ``metric="pose"`` (default) uses
``d = |t_a - t_b| + w_rot * angle(R_a, R_b) + w_joint * |q_a - q_b| / sqrt(dof)`` with translations
in metres, angles in radians and joints normalised by their ranges.
"""

from __future__ import annotations

import numpy as np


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
        import fpsample

        idx = fpsample.fps_sampling(np.ascontiguousarray(T[:, :3, 3], dtype=np.float32), k, start_idx=start)
        return np.asarray(idx, dtype=np.int64)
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
