"""A dense grid of exact signed distances with trilinear interpolation: the sampler's fast path.

Nodes hold exact distances (:class:`ngdata.sdf.SignedDistance`); between nodes the value is
trilinear (error well under the spacing near flat surfaces, at most ~0.9 x spacing at sharp
edges). Outside the grid the value is the distance to the object's bounding box, a lower bound
of the true distance, so sphere tracing stays safe. Units: metres, negative inside.

Lookups run in a compiled Warp kernel on the CPU over the node values stored flat (6-7x the NumPy
gather at the sampler's batch sizes, ``python bench/sampler.py --grid``; with the values as a 3-D
Warp array the kernel took 2.2x as long); :func:`trilinear_numpy` is the same function in NumPy,
the reference the kernel is tested against. Other kernels look the grid up through the same
``wp.func`` (:func:`warp_trilinear`, used by :mod:`ngdata.closing`).

``cache=True`` keeps the node values in the user cache, keyed by the mesh, the grid's spacing and
margin, and :data:`GRID_VERSION`: the cracker box's 0.9 million exact distances take about 4 s, and
every sampler run on an object needs the same ones.
"""

from __future__ import annotations

import logging
import os
import tempfile
import threading
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

GRID_VERSION = 2  # bumped when the node values' computation changes (the cache key)
#: Most nodes a grid may have (8.4 million: 34 MB of float32 values, 15-40 s of exact queries on two
#: cores). A grid that would have more at the spacing asked for gets the smallest spacing that stays
#: within it (logged): a 2 mm grid on a 1.5 m object would need 0.5 billion nodes (tens of GB).
#: The largest YCB object at 2 mm (072-a_toy_airplane) has 3.2 million.
MAX_NODES = 2**23
#: Nodes evaluated per batch while filling a grid (bounds the temporary node coordinates).
_NODES_PER_BATCH = 2**20
_LOCK = threading.Lock()
_kernel = None


def warp_trilinear():
    """(warp, trilinear): Warp and the grid's lookup as a ``wp.func`` of :meth:`SDFGrid.warp_args`
    and a point, for kernels that look up the grid themselves (:mod:`ngdata.closing`). Built once
    (Warp initialised by :mod:`ngdata.sdf`)."""
    return _build()[:2]


def _build():
    global _kernel
    with _LOCK:
        if _kernel is None:
            from ngdata.sdf import _warp

            wp = _warp()

            @wp.func
            def trilinear(values: wp.array(dtype=wp.float32), shape: wp.vec3i, lo: wp.vec3, inv_spacing: float,
                          bbox_lo: wp.vec3, bbox_hi: wp.vec3, p: wp.vec3):
                # values: the (nx, ny, nz) node values flattened in C order (Warp's CPU code indexes
                # flat arrays an order of magnitude faster than 3-D ones)
                u = (p - lo) * inv_spacing
                nx = shape[0]
                ny = shape[1]
                nz = shape[2]
                if (u[0] < 0.0 or u[1] < 0.0 or u[2] < 0.0 or u[0] > float(nx - 1) or u[1] > float(ny - 1)
                        or u[2] > float(nz - 1)):
                    gap = wp.vec3(wp.max(wp.max(bbox_lo[0] - p[0], p[0] - bbox_hi[0]), 0.0),
                                  wp.max(wp.max(bbox_lo[1] - p[1], p[1] - bbox_hi[1]), 0.0),
                                  wp.max(wp.max(bbox_lo[2] - p[2], p[2] - bbox_hi[2]), 0.0))
                    return wp.length(gap)
                x = wp.min(int(wp.floor(u[0])), nx - 2)
                y = wp.min(int(wp.floor(u[1])), ny - 2)
                z = wp.min(int(wp.floor(u[2])), nz - 2)
                fx = u[0] - float(x)
                fy = u[1] - float(y)
                fz = u[2] - float(z)
                sx = ny * nz
                i = (x * ny + y) * nz + z  # node (x, y, z); +1 in z, +nz in y, +sx in x
                c00 = values[i] * (1.0 - fx) + values[i + sx] * fx
                c10 = values[i + nz] * (1.0 - fx) + values[i + sx + nz] * fx
                c01 = values[i + 1] * (1.0 - fx) + values[i + sx + 1] * fx
                c11 = values[i + nz + 1] * (1.0 - fx) + values[i + sx + nz + 1] * fx
                c0 = c00 * (1.0 - fy) + c10 * fy
                c1 = c01 * (1.0 - fy) + c11 * fy
                return c0 * (1.0 - fz) + c1 * fz

            @wp.kernel
            def grid_lookup(values: wp.array(dtype=wp.float32), shape: wp.vec3i, lo: wp.vec3, inv_spacing: float,
                            bbox_lo: wp.vec3, bbox_hi: wp.vec3, points: wp.array(dtype=wp.vec3),
                            out: wp.array(dtype=wp.float32)):
                i = wp.tid()
                out[i] = trilinear(values, shape, lo, inv_spacing, bbox_lo, bbox_hi, points[i])

            _kernel = (wp, trilinear, grid_lookup)
    return _kernel


class SDFGrid:
    """Signed distance of an object sampled on a regular grid.

    Parameters
    ----------
    vertices, faces : the watertight mesh (metres)
    spacing : grid spacing, metres
    margin : how far the grid extends beyond the mesh's bounding box, metres
    cache : keep (and reuse) the node values in the user cache
    max_nodes : the most nodes; a larger grid gets a coarser spacing (``self.spacing``, logged)
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spacing: float = 0.002, margin: float = 0.03,
                 cache: bool = False, max_nodes: int = MAX_NODES):
        if not (spacing > 0 and np.isfinite(spacing) and margin >= 0):
            raise ValueError(f"SDFGrid needs a positive spacing and a margin >= 0, got {spacing!r}, {margin!r}")
        v = np.asarray(vertices, float)
        self.bbox_lo, self.bbox_hi = v.min(axis=0), v.max(axis=0)
        self.lo = self.bbox_lo - margin
        span = self.bbox_hi + margin - self.lo
        self.requested_spacing = float(spacing)
        while int(np.prod(np.ceil(span / spacing).astype(int) + 1)) > max_nodes:
            spacing *= 1.01
        if spacing != self.requested_spacing:
            log.info("SDF grid of %.3g x %.3g x %.3g m: spacing %.3g m instead of %.3g m, to stay within %d nodes",
                     *span, spacing, self.requested_spacing, max_nodes)
        self.spacing = float(spacing)
        self.shape = np.ceil(span / spacing).astype(int) + 1
        self.hi = self.lo + (self.shape - 1) * spacing
        axes = [self.lo[i] + spacing * np.arange(self.shape[i]) for i in range(3)]
        self._wp_values = None
        path = _cache_path(v, faces, self.spacing, margin) if cache else None
        cached = _load_cached(path, tuple(self.shape)) if path is not None else None
        if cached is not None:
            self.values = cached
            return
        from ngdata.sdf import SignedDistance

        sd = SignedDistance(v, faces)
        self.values = np.empty(tuple(self.shape), np.float32)
        slab = max(1, _NODES_PER_BATCH // int(self.shape[1] * self.shape[2]))  # x-slabs per batch
        for i in range(0, int(self.shape[0]), slab):
            nodes = np.stack(np.meshgrid(axes[0][i:i + slab], axes[1], axes[2], indexing="ij"), axis=-1)
            self.values[i:i + slab] = sd(nodes.reshape(-1, 3)).reshape(nodes.shape[:3])
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npy.partial")
            with os.fdopen(fd, "wb") as f:
                np.save(f, self.values)
            os.replace(tmp, path)  # whole or not at all: a parallel run reads one or the other

    def warp_args(self) -> list:
        """The grid as the first arguments of the Warp ``trilinear`` function: the flat node values
        (made once), shape, lower corner, 1 / spacing and the mesh's bounding box."""
        wp = _build()[0]
        if self._wp_values is None:
            self._wp_values = wp.array(self.values.ravel(), dtype=wp.float32, device="cpu")
        return [self._wp_values, wp.vec3i(*(int(n) for n in self.shape)), wp.vec3(*self.lo), 1.0 / self.spacing,
                wp.vec3(*self.bbox_lo), wp.vec3(*self.bbox_hi)]

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (...,) float32 of points (..., 3), metres."""
        p = np.ascontiguousarray(points, dtype=np.float32)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        out = np.empty(len(p), np.float32)
        if len(p) == 0:
            return out.reshape(shape)
        wp, _, kernel = _build()
        wp.launch(kernel, dim=len(p), device="cpu", inputs=[
            *self.warp_args(), wp.array(p, dtype=wp.vec3, device="cpu", copy=False), wp.array(out, dtype=wp.float32, device="cpu", copy=False)])
        return out.reshape(shape)


def _cache_path(vertices: np.ndarray, faces: np.ndarray, spacing: float, margin: float) -> Path:
    """Where a grid's node values are cached: a hash of the mesh (float64 vertices, int64 faces),
    spacing, margin and :data:`GRID_VERSION`."""
    from ngdata.assets import mesh_cache_file

    return mesh_cache_file("sdfgrid", vertices, faces, f"{spacing!r}/{float(margin)!r}/v{GRID_VERSION}", ".npy")


def _load_cached(path: Path, shape: tuple[int, ...]) -> np.ndarray | None:
    """The cached node values at ``path`` if they exist and are float32 of ``shape``; else None (a
    file that cannot be read or is of another shape is logged, and recomputed by the caller)."""
    if not path.exists():
        return None
    try:
        values = np.load(path)
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable cached SDF grid (%s), recomputing", path, exc)
        return None
    if values.shape != shape or values.dtype != np.float32:
        log.warning("%s: cached SDF grid of shape %s %s, not %s float32, recomputing", path, values.shape,
                    values.dtype, shape)
        return None
    return values


def trilinear_numpy(grid: SDFGrid, points: np.ndarray) -> np.ndarray:
    """:meth:`SDFGrid.__call__` in NumPy (float64): signed distance (...,) of points (..., 3), metres."""
    p = np.asarray(points, float)
    shape = p.shape[:-1]
    p = p.reshape(-1, 3)
    u = (p - grid.lo) / grid.spacing
    inside = np.all((u >= 0) & (u <= grid.shape - 1), axis=1)
    out = np.empty(len(p), np.float64)
    q = p[~inside]
    out[~inside] = np.linalg.norm(np.maximum(np.maximum(grid.bbox_lo - q, q - grid.bbox_hi), 0.0), axis=1)
    ui = u[inside]
    i0 = np.minimum(np.floor(ui).astype(np.int64), grid.shape - 2)
    f = ui - i0
    V = grid.values
    x, y, z = i0[:, 0], i0[:, 1], i0[:, 2]
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    c00 = V[x, y, z] * (1 - fx) + V[x + 1, y, z] * fx
    c10 = V[x, y + 1, z] * (1 - fx) + V[x + 1, y + 1, z] * fx
    c01 = V[x, y, z + 1] * (1 - fx) + V[x + 1, y, z + 1] * fx
    c11 = V[x, y + 1, z + 1] * (1 - fx) + V[x + 1, y + 1, z + 1] * fx
    out[inside] = (c00 * (1 - fy) + c10 * fy) * (1 - fz) + (c01 * (1 - fy) + c11 * fy) * fz
    return out.reshape(shape)
