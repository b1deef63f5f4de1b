"""A dense grid of exact signed distances with trilinear interpolation: the sampler's fast path.

Nodes hold exact distances (:class:`ngdata.sdf.SignedDistance`); between nodes the value is
trilinear (error well under the spacing near flat surfaces, at most ~0.9 x spacing at sharp
edges). Outside the grid the value is the distance to the object's bounding box, a lower bound
of the true distance, so sphere tracing stays safe. Units: metres, negative inside.
"""

from __future__ import annotations

import numpy as np


class SDFGrid:
    """Signed distance of an object sampled on a regular grid.

    Parameters
    ----------
    vertices, faces : the watertight mesh (metres)
    spacing : grid spacing, metres
    margin : how far the grid extends beyond the mesh's bounding box, metres
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spacing: float = 0.002, margin: float = 0.03):
        from ngdata.sdf import SignedDistance

        v = np.asarray(vertices, float)
        self.bbox_lo, self.bbox_hi = v.min(axis=0), v.max(axis=0)
        self.lo = self.bbox_lo - margin
        self.spacing = float(spacing)
        self.shape = np.ceil((self.bbox_hi + margin - self.lo) / spacing).astype(int) + 1
        self.hi = self.lo + (self.shape - 1) * spacing
        axes = [self.lo[i] + spacing * np.arange(self.shape[i]) for i in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        self.values = SignedDistance(v, faces)(nodes).reshape(tuple(self.shape)).astype(np.float32)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (...,) of points (..., 3), metres."""
        p = np.asarray(points, float)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        u = (p - self.lo) / self.spacing
        inside = np.all((u >= 0) & (u <= self.shape - 1), axis=1)
        out = np.empty(len(p), np.float64)
        if (~inside).any():
            q = p[~inside]
            gap = np.maximum(np.maximum(self.bbox_lo - q, q - self.bbox_hi), 0.0)
            out[~inside] = np.linalg.norm(gap, axis=1)
        if inside.any():
            ui = u[inside]
            i0 = np.minimum(np.floor(ui).astype(np.int64), self.shape - 2)
            f = ui - i0
            V = self.values
            x, y, z = i0[:, 0], i0[:, 1], i0[:, 2]
            fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
            c00 = V[x, y, z] * (1 - fx) + V[x + 1, y, z] * fx
            c10 = V[x, y + 1, z] * (1 - fx) + V[x + 1, y + 1, z] * fx
            c01 = V[x, y, z + 1] * (1 - fx) + V[x + 1, y, z + 1] * fx
            c11 = V[x, y + 1, z + 1] * (1 - fx) + V[x + 1, y + 1, z + 1] * fx
            c0 = c00 * (1 - fy) + c10 * fy
            c1 = c01 * (1 - fy) + c11 * fy
            out[inside] = c0 * (1 - fz) + c1 * fz
        return out.reshape(shape)
