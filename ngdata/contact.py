"""Object-centric contact maps and the per-object normalisation (pure array functions).

- :func:`object_point_set`: one fixed point set per object (farthest-point samples of its surface,
  with normals), shared by every grasp of that object so that contact maps are comparable.
- :func:`contact_map`: ``phi(p) = exp(-d(p) / alpha)`` for each object point ``p``, with ``d`` the
  distance to the hand's surface (exact, to the posed watertight hand mesh), in the same unit as
  ``alpha`` (metres by default; divide both by the scene scale for normalised units).
- :func:`scene_normalisation`: one offset and scale per object, shared by all hands, that puts
  every scene (object and hands) inside the unit sphere with a margin.
"""

from __future__ import annotations

import numpy as np

DEFAULT_ALPHA_M = 0.05

#: Sign method for posed hand meshes. The boolean unions of hand links carry sliver triangles
#: on which pseudo-normal signs fail (up to 4.5 % of SDF samples of a Fetch scene came out with
#: the wrong sign); the generalised winding number is robust there, at half the speed.
HAND_SIGN = "winding"


def object_point_set(obj, n: int = 2048, seed: int = 0, oversample: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points on the object's surface (metres, object frame) and their outward normals,
    chosen by farthest-point sampling from ``oversample x n`` seeded area-uniform samples."""
    import fpsample

    pts, nrm = obj.sample_surface(n * oversample, seed=seed)
    idx = np.asarray(fpsample.fps_sampling(np.ascontiguousarray(pts, np.float32), n, start_idx=0), np.int64)
    return pts[idx], nrm[idx]


def contact_map(object_points: np.ndarray, hand_mesh, alpha: float = DEFAULT_ALPHA_M) -> np.ndarray:
    """(P,) contact values in (0, 1] of object points (P, 3) for a posed hand mesh (same frame).

    Object points inside the hand (penetration) count as distance 0 (value 1).
    """
    from ngdata.sdf import SignedDistance

    if alpha <= 0:
        raise ValueError(f"alpha must be positive, got {alpha}")
    d = SignedDistance(hand_mesh.vertices, hand_mesh.faces, sign=HAND_SIGN)(object_points)
    return np.exp(-np.maximum(d, 0.0) / alpha).astype(np.float32)


def scene_normalisation(object_vertices: np.ndarray, hand_points: list[np.ndarray],
                        margin: float = 0.03) -> tuple[np.ndarray, float]:
    """Offset (3,) and scale (scalar) with ``(p - offset) / scale`` inside the unit sphere.

    The offset is the object's bounding-box centre; the scale is the largest distance from it to
    any object vertex or hand point of any scene, divided by ``1 - margin``. One pair per object,
    shared by all its hands, so relative hand sizes stay true.
    """
    v = np.asarray(object_vertices, float)
    offset = 0.5 * (v.min(axis=0) + v.max(axis=0))
    radius = np.linalg.norm(v - offset, axis=1).max()
    for pts in hand_points:
        p = np.asarray(pts, float).reshape(-1, 3)
        if len(p):
            radius = max(radius, np.linalg.norm(p - offset, axis=1).max())
    if not 0 <= margin < 1:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    return offset, float(radius / (1.0 - margin))
