"""Batched exact signed distance to a watertight triangle mesh.

Distances are exact point-to-triangle distances (float32 arithmetic, ~1e-7 m error) from a BVH
(NVIDIA Warp, CPU device), with the sign from the angle-weighted pseudo-normal of the closest
feature, which is exact for a watertight, consistently wound mesh (where the closest point lies inside
a face, that face's normal decides: Warp's own sign can cancel at ties between parts of the surface). Convention: metres, negative
inside, positive outside. Queries are split over threads (Warp's CPU launches release the GIL).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

log = logging.getLogger(__name__)

_WARP_LOCK = threading.Lock()
_wp = None
_kernels: dict[str, object] = {}


@contextlib.contextmanager
def _quiet_stderr():
    """Swallow native writes to fd 2 (re-logged at DEBUG level)."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, ValueError, OSError):  # no real stderr (e.g. captured)
        yield
        return
    saved = os.dup(fd)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode(errors="replace").strip()
            if text:
                log.debug("warp: %s", text)


def _warp():
    """Import and initialise Warp once (quietly), and build the query kernels."""
    global _wp
    with _WARP_LOCK:
        if _wp is None:
            import warp as wp

            wp.config.log_level = wp.LOG_WARNING
            wp.config.quiet = True  # no init banner: it goes to stdout, which a --json command owns
            with _quiet_stderr():  # the native layer warns on stderr that no CUDA driver exists
                wp.init()

            @wp.kernel
            def signed_distance_kernel(
                mesh_id: wp.uint64,
                points: wp.array(dtype=wp.vec3),
                max_dist: float,
                winding: int,
                out_dist: wp.array(dtype=float),
                out_closest: wp.array(dtype=wp.vec3),
                out_face: wp.array(dtype=int),
            ):
                i = wp.tid()
                p = points[i]
                q = wp.mesh_query_point_sign_normal(mesh_id, p, max_dist)
                if winding != 0:
                    q = wp.mesh_query_point_sign_winding_number(mesh_id, p, max_dist, 2.0, 0.5)
                if q.result:
                    c = wp.mesh_eval_position(mesh_id, q.face, q.u, q.v)
                    d = wp.length(p - c)
                    sign = q.sign
                    if winding == 0 and d > 0.0:
                        # Warp's normal sign sums the normals of every face within a small epsilon of
                        # the closest distance, wherever they lie: at a tie between two parts of the
                        # surface (midway between two bodies, the centre of a box) they cancel. Where
                        # p - c lies along the closest face's normal, that face alone decides the sign.
                        cos = wp.dot(p - c, wp.mesh_eval_face_normal(mesh_id, q.face)) / d
                        if wp.abs(cos) > 0.999:
                            sign = wp.sign(cos)
                    out_dist[i] = sign * d
                    out_closest[i] = c
                    out_face[i] = q.face
                else:
                    out_dist[i] = max_dist
                    out_closest[i] = p
                    out_face[i] = -1

            _kernels["sdf"] = signed_distance_kernel
            _wp = wp
    return _wp


def default_threads() -> int:
    """Worker threads for queries: ``NGDATA_THREADS`` or the number of usable cores."""
    env = os.environ.get("NGDATA_THREADS")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class SignedDistance:
    """Exact signed distance queries against one watertight mesh, BVH built once.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int, counter-clockwise seen from outside
    sign : ``normal`` (pseudo-normal; exact for watertight meshes) or ``winding`` (generalised
        winding number; robust for meshes with holes, slower)
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, sign: str = "normal"):
        wp = _warp()
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.faces) == 0:
            raise ValueError("SignedDistance needs (V, 3) vertices and a non-empty (F, 3) faces")
        self._points = wp.array(self.vertices, dtype=wp.vec3, device="cpu")
        self._indices = wp.array(self.faces.ravel(), dtype=int, device="cpu")
        if sign not in ("normal", "winding"):
            raise ValueError(f"sign must be 'normal' or 'winding', got {sign!r}")
        self._winding = int(sign == "winding")
        self._mesh = wp.Mesh(points=self._points, indices=self._indices, support_winding_number=bool(self._winding))
        extent = float(np.ptp(self.vertices, axis=0).max())
        self._far = 1e3 * max(extent, 1e-3)

    def query(
        self, points: np.ndarray, threads: int | None = None, max_dist: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance, closest surface point and closest face for each point.

        Parameters
        ----------
        points : (N, 3) float, metres, in the mesh's frame
        threads : worker threads (default: :func:`default_threads`)
        max_dist : optional search radius; points farther than it get ``+max_dist`` and face -1

        Returns
        -------
        sdf : (N,) float32, metres, negative inside
        closest : (N, 3) float32, metres
        face : (N,) int32
        """
        wp = _warp()
        pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        n = len(pts)
        dist = np.empty(n, np.float32)
        closest = np.empty((n, 3), np.float32)
        face = np.empty(n, np.int32)
        if n == 0:
            return dist, closest, face
        radius = float(self._far if max_dist is None else max_dist)
        k = min(threads or default_threads(), max(1, n // 4096))
        bounds = np.linspace(0, n, k + 1).astype(int)

        def run(i: int) -> None:
            a, b = int(bounds[i]), int(bounds[i + 1])
            if a == b:
                return
            p = wp.array(pts[a:b], dtype=wp.vec3, device="cpu")
            d = wp.empty(b - a, dtype=float, device="cpu")
            c = wp.empty(b - a, dtype=wp.vec3, device="cpu")
            f = wp.empty(b - a, dtype=int, device="cpu")
            wp.launch(_kernels["sdf"], dim=b - a, inputs=[self._mesh.id, p, radius, self._winding, d, c, f], device="cpu")
            dist[a:b] = d.numpy()
            closest[a:b] = c.numpy()
            face[a:b] = f.numpy()

        if k == 1:
            run(0)
        else:
            with ThreadPoolExecutor(k) as ex:
                list(ex.map(run, range(k)))
        return dist, closest, face

    def __call__(self, points: np.ndarray, threads: int | None = None) -> np.ndarray:
        """Signed distance (N,) in metres, negative inside."""
        return self.query(points, threads=threads)[0]


def winding_signed_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance (N,) with the sign from the generalised winding number (holes tolerated)."""
    return SignedDistance(vertices, faces, sign="winding")(points)
