"""Object-centric contact maps and the per-object normalisation (pure array functions).

- :func:`object_point_set`: one fixed point set per object (farthest-point samples of its surface,
  with normals), shared by every grasp of that object so that contact maps are comparable.
- :func:`contact_map`: ``phi(p) = exp(-d(p) / alpha)`` for each object point ``p``, with ``d`` the
  distance to the hand's surface (exact, to the posed watertight hand mesh), in the same unit as
  ``alpha`` (metres by default; divide both by the scene scale for normalised units).
- :func:`object_normalisation`: one offset and scale per object from the object alone (the default,
  the authors' rule: vertex mean, 3 x the largest vertex radius), the same in every store of it.
- :func:`scene_normalisation`: the older rule (``normalisation=scene``): the bounding-box centre, and
  the largest radius over the object *and every hand point of the store's scenes*, so the scale
  depends on which grasps a store holds.
- :func:`points_outside_unit_sphere`: how many points a normalisation leaves outside the unit sphere.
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
    from ngdata.fps import farthest_point_sampling

    pts, nrm = obj.sample_surface(n * oversample, seed=seed)
    idx = farthest_point_sampling(pts, n, start=0)  # float32 squared distances, as fpsample's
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


NORMALISATIONS = ("object", "scene")


def object_normalisation(object_vertices: np.ndarray, radius_factor: float = 3.0) -> tuple[np.ndarray, float]:
    """Offset (3,) and scale (scalar, metres) from the object's vertices (V, 3) alone.

    The authors' rule: the offset is the mean of the vertices; the scale is ``radius_factor`` times
    the largest distance from it to a vertex, so the object fills a sphere of radius
    ``1 / radius_factor`` and the hands have room around it (a hand part further than that from
    the object's centre falls outside the unit sphere: count it with :func:`points_outside_unit_sphere`).
    """
    v = np.asarray(object_vertices, float).reshape(-1, 3)
    if len(v) == 0:
        raise ValueError("object_normalisation: the object has no vertices")
    if not radius_factor >= 1:
        raise ValueError(f"radius_factor must be >= 1, got {radius_factor}")
    offset = v.mean(axis=0)
    radius = float(np.linalg.norm(v - offset, axis=1).max())
    return offset, radius_factor * radius


def points_outside_unit_sphere(points_m: np.ndarray, offset: np.ndarray, scale: float) -> int:
    """Number of points (N, 3), metres, whose normalised position ``(p - offset) / scale`` has norm > 1."""
    p = (np.asarray(points_m, float).reshape(-1, 3) - offset) / scale
    return int((np.linalg.norm(p, axis=1) > 1.0).sum())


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
