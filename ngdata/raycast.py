"""Ray casting against labelled triangle meshes (NVIDIA Warp BVH, CPU device) and a pinhole camera.

:class:`RayCaster` concatenates a list of meshes into one Warp BVH, remembering which mesh each
face came from, and casts batches of rays with ``wp.mesh_query_ray`` (one kernel launch per worker
thread, like :class:`ngdata.sdf.SignedDistance`). Hits are exact ray-triangle intersections in
float32 (relative error ~1e-7), so a hit point lies on its triangle to well under a micrometre for
scenes of tens of centimetres.

The camera helpers are plain numpy and follow PyBullet's conventions (``computeViewMatrix``, i.e.
gluLookAt, and ``computeProjectionMatrixFOV``): a view matrix maps world to camera coordinates with
x right, y up and z backwards (visible points have z < 0); the square image of ``size`` pixels has
the vertical and horizontal field of view ``fov_deg`` and intrinsics fx = fy = 0.5 size /
tan(fov / 2), cx = cy = size / 2. Pixel (row r, column c), row 0 at the top of the image, is
sampled at its centre (c + 0.5, r + 0.5). Units are metres throughout.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ngdata.sdf import _quiet_stderr, _warp, default_threads

log = logging.getLogger(__name__)

_LOCK = threading.Lock()
_kernels: dict[str, object] = {}

#: Rays per worker thread below which a batch is not split further.
MIN_RAYS_PER_THREAD = 16384


def _ray_kernels():
    """Warp (initialised by :func:`ngdata.sdf._warp`) and this module's two ray kernels, compiled once."""
    wp = _warp()
    with _LOCK:
        if not _kernels:
            wp.set_module_options({"enable_backward": False})  # forward only: half the compile time

            @wp.kernel
            def rays_kernel(
                mesh_id: wp.uint64,
                start: int,
                origins: wp.array(dtype=wp.vec3),
                directions: wp.array(dtype=wp.vec3),
                max_t: float,
                out_t: wp.array(dtype=float),
                out_face: wp.array(dtype=int),
            ):
                i = wp.tid() + start
                q = wp.mesh_query_ray(mesh_id, origins[i], directions[i], max_t)
                if q.result:
                    out_t[i] = q.t
                    out_face[i] = q.face
                else:
                    out_t[i] = wp.inf
                    out_face[i] = -1

            @wp.kernel
            def pinhole_kernel(
                mesh_id: wp.uint64,
                start: int,
                rotations: wp.array(dtype=wp.mat33),
                eyes: wp.array(dtype=wp.vec3),
                pixel_dirs: wp.array(dtype=wp.vec3),
                stretch: wp.array(dtype=float),
                near: float,
                far: float,
                out_t: wp.array(dtype=float),
                out_face: wp.array(dtype=int),
            ):
                # ray i is pixel p of view v; it starts on the near plane and ends on the far plane
                i = wp.tid() + start
                n_pix = pixel_dirs.shape[0]
                v = i // n_pix
                p = i - v * n_pix
                d = rotations[v] @ pixel_dirs[p]
                s = stretch[p]
                q = wp.mesh_query_ray(mesh_id, eyes[v] + d * (near * s), d, (far - near) * s)
                if q.result:
                    out_t[i] = near * s + q.t
                    out_face[i] = q.face
                else:
                    out_t[i] = wp.inf
                    out_face[i] = -1

            with _quiet_stderr():  # the native compiler may talk on stderr the first time
                wp.load_module(rays_kernel.module, device="cpu")
            _kernels["rays"], _kernels["pinhole"] = rays_kernel, pinhole_kernel
    return wp, _kernels


def _split_launch(wp, kernel, n: int, inputs_for, threads: int | None, after=None) -> list:
    """Launch ``kernel`` over ``n`` items as contiguous ranges, one launch per worker thread.

    ``inputs_for(start)`` gives the launch inputs of the range that begins at ``start`` (the kernels
    add ``start`` to their thread index; Warp's CPU launches release the GIL, so ranges run in
    parallel). ``after(a, b)``, when given, runs in the same worker once its range [a, b) is done;
    its results come back in range order (so they do not depend on the number of threads).
    """
    k = max(1, min(threads or default_threads(), n // MIN_RAYS_PER_THREAD))
    bounds = np.linspace(0, n, k + 1).astype(int)

    def run(i: int):
        a, b = int(bounds[i]), int(bounds[i + 1])
        if b > a:
            wp.launch(kernel, dim=b - a, inputs=inputs_for(a), device="cpu")
        return after(a, b) if after is not None else None

    if k == 1:
        return [run(0)]
    with ThreadPoolExecutor(k) as ex:
        return list(ex.map(run, range(k)))


@dataclass
class RayHits:
    """Closest hits of a batch of N rays (misses: t = inf, label = face = -1, normal = NaN)."""

    t: np.ndarray  # (N,) float64, metres along the unit ray direction from its origin
    label: np.ndarray  # (N,) int64, index of the mesh hit (its position in the caster's list)
    face: np.ndarray  # (N,) int64, face index within the caster's concatenated faces
    normal: np.ndarray  # (N, 3) float64, unit geometric normal of the face hit (its winding, not flipped)

    @property
    def hit(self) -> np.ndarray:
        """(N,) bool, rays that hit something."""
        return self.face >= 0


class RayCaster:
    """Closest-hit ray queries against a list of meshes, one BVH built once.

    Parameters
    ----------
    meshes : list of trimesh.Trimesh (or anything with ``vertices`` (V, 3) and ``faces`` (F, 3)),
        all in one frame (metres). Hits report the index of the mesh they land on as ``label``.
    """

    def __init__(self, meshes):
        if not len(meshes):
            raise ValueError("RayCaster needs at least one mesh")
        wp = _warp()
        verts, faces, counts, base = [], [], [], 0
        for m in meshes:
            v = np.asarray(m.vertices, np.float64).reshape(-1, 3)
            f = np.asarray(m.faces, np.int64).reshape(-1, 3)
            verts.append(v)
            faces.append(f + base)
            counts.append(len(f))
            base += len(v)
        self.vertices = np.concatenate(verts)  # (V, 3) float64, metres
        self.faces = np.concatenate(faces)  # (F, 3) int64 into vertices
        if len(self.faces) == 0:
            raise ValueError("RayCaster needs at least one face")
        self.face_label = np.repeat(np.arange(len(meshes)), counts)  # (F,) mesh index of each face
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        #: (F, 3) unit face normals by the faces' winding (float64); degenerate faces get NaN
        self.face_normals = np.where(norm > 0, n / np.where(norm > 0, norm, 1.0), np.nan)
        # The BVH holds float32 vertices about the scene's centre, so float32 keeps its precision
        # for scenes far from the origin; origins are shifted by the same offset.
        self.offset = 0.5 * (self.vertices.min(axis=0) + self.vertices.max(axis=0))
        self.extent = float(np.ptp(self.vertices, axis=0).max())
        self._points = wp.array(np.ascontiguousarray(self.vertices - self.offset, np.float32), dtype=wp.vec3,
                                device="cpu")
        self._indices = wp.array(np.ascontiguousarray(self.faces.ravel(), np.int32), dtype=int, device="cpu")
        self._mesh = wp.Mesh(points=self._points, indices=self._indices)

    def cast_faces(self, origins: np.ndarray, directions: np.ndarray, max_t: float | None = None,
                   threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Raw closest hits: ``t`` (N,) float32 (inf for a miss) and ``face`` (N,) int32 (-1).

        Parameters
        ----------
        origins : (N, 3) float, metres, the caster's frame
        directions : (N, 3) float, unit vectors (``t`` is then a distance in metres)
        max_t : hits farther than this along the ray are misses (default: far beyond the scene)
        threads : worker threads (default: :func:`ngdata.sdf.default_threads`)
        """
        wp, kernels = _ray_kernels()
        o = np.ascontiguousarray(np.asarray(origins).reshape(-1, 3) - self.offset, np.float32)
        d = np.ascontiguousarray(np.asarray(directions).reshape(-1, 3), np.float32)
        if len(o) != len(d):
            raise ValueError(f"cast: {len(o)} origins but {len(d)} directions")
        n = len(o)
        t = np.empty(n, np.float32)
        face = np.empty(n, np.int32)
        if n == 0:
            return t, face
        if max_t is None:
            max_t = 2.0 * (float(np.linalg.norm(o, axis=1).max()) + self.extent) + 1.0
        # the Warp arrays alias the numpy memory: the kernel writes straight into t and face
        arrays = [wp.array(x, dtype=dt, device="cpu", copy=False)
                  for x, dt in ((o, wp.vec3), (d, wp.vec3), (t, float), (face, int))]
        mesh_id = self._mesh.id
        _split_launch(wp, kernels["rays"], n,
                      lambda a: [mesh_id, a, arrays[0], arrays[1], float(max_t), arrays[2], arrays[3]], threads)
        return t, face

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_t: float | None = None,
             threads: int | None = None) -> RayHits:
        """Closest hit of each ray (see :meth:`cast_faces` for the arguments), as :class:`RayHits`."""
        t32, f32 = self.cast_faces(origins, directions, max_t=max_t, threads=threads)
        face = f32.astype(np.int64)
        hit = face >= 0
        label = np.full(len(face), -1, np.int64)
        label[hit] = self.face_label[face[hit]]
        normal = np.full((len(face), 3), np.nan)
        normal[hit] = self.face_normals[face[hit]]
        return RayHits(t32.astype(np.float64), label, face, normal)


    def cast_pinhole(self, extrinsics: np.ndarray, size: int, fov_deg: float, near: float, far: float,
                     threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Raw closest hits of every pixel-centre ray of one or more pinhole cameras.

        The same rays as :func:`camera_rays` (made in float32 inside the kernel, so no (V, P, 3)
        arrays are built): ray ``v * size**2 + p`` is pixel ``p`` (row-major) of camera ``v``, from
        the near plane to the far plane (depths ``near`` and ``far`` in front of the eye, metres).

        Parameters
        ----------
        extrinsics : (4, 4) or (V, 4, 4) world -> camera, rigid
        size, fov_deg : square image size in pixels and field of view in degrees

        Returns
        -------
        t : (V * size**2,) float32, metres from the eye along the unit ray (inf for a miss)
        face : (V * size**2,) int32, face index (-1 for a miss)
        """
        t, face, _ = self._pinhole(extrinsics, size, fov_deg, near, far, threads)
        return t, face

    def _pinhole(self, extrinsics, size, fov_deg, near, far, threads, after=None):
        """:meth:`cast_pinhole`, with ``after(a, b, t, face)`` run per worker range (see :func:`_split_launch`)."""
        wp, kernels = _ray_kernels()
        E = np.asarray(extrinsics, np.float64).reshape(-1, 4, 4)
        R = E[:, :3, :3]
        eyes = -np.einsum("vji,vj->vi", R, E[:, :3, 3]) - self.offset
        d_cam, stretch = camera_directions(size, fov_deg)
        n = len(E) * len(d_cam)
        t = np.empty(n, np.float32)
        face = np.empty(n, np.int32)
        args = [wp.array(np.ascontiguousarray(x, np.float32), dtype=dt, device="cpu")
                for x, dt in ((np.transpose(R, (0, 2, 1)), wp.mat33), (eyes, wp.vec3), (d_cam, wp.vec3),
                              (stretch, float))]
        out = [wp.array(t, dtype=float, device="cpu", copy=False), wp.array(face, dtype=int, device="cpu", copy=False)]
        mesh_id = self._mesh.id
        parts = _split_launch(wp, kernels["pinhole"], n, lambda a: [mesh_id, a, *args, float(near), float(far), *out],
                              threads, None if after is None else (lambda a, b: after(a, b, t, face)))
        return t, face, parts


@dataclass
class CameraHits:
    """The pixels of pinhole cameras that see a surface (H hits, ordered by view, then pixel)."""

    view: np.ndarray  # (H,) int64, camera index
    pixel: np.ndarray  # (H,) int64, row-major pixel index (row = pixel // size, column = pixel % size)
    points: np.ndarray  # (H, 3) float64, world frame, metres, on the surface hit
    normals: np.ndarray  # (H, 3) float64, unit geometric normal of the face hit, turned to face the camera
    label: np.ndarray  # (H,) int64, index of the mesh hit
    face: np.ndarray  # (H,) int64, face index within the caster's concatenated faces
    depth: np.ndarray  # (H,) float64, metres in front of the camera (-z in the camera frame)


def camera_hits(caster: RayCaster, extrinsics: np.ndarray, size: int, fov_deg: float, near: float, far: float,
                threads: int | None = None) -> CameraHits:
    """Everything the cameras see (see :meth:`RayCaster.cast_pinhole` for the arguments).

    Hit points are rebuilt in float64 from the float32 distances along float64 rays (the ray each
    kernel thread made agrees to ~1e-7 rad). A degenerate face (no area) hit by float rounding gets
    the normal facing straight back along the ray. Each worker thread gathers the hits of its own
    rays; the result does not depend on the number of threads.
    """
    E = np.asarray(extrinsics, np.float64).reshape(-1, 4, 4)
    d_cam, stretch = camera_directions(size, fov_deg)
    R = E[:, :3, :3]
    eyes = -np.einsum("vji,vj->vi", R, E[:, :3, 3])
    n_pix = size * size

    def gather(a: int, b: int, t_all: np.ndarray, face_all: np.ndarray):
        idx = np.flatnonzero(face_all[a:b] >= 0) + a
        view, pixel = np.divmod(idx, n_pix)
        f = face_all[idx].astype(np.int64)
        t = t_all[idx].astype(np.float64)
        dirs = np.empty((len(idx), 3))
        points = np.empty((len(idx), 3))
        v0 = a // n_pix
        cuts = np.searchsorted(view, np.arange(v0, (b - 1) // n_pix + 2))
        for v, (i, j) in enumerate(zip(cuts[:-1], cuts[1:], strict=True), start=v0):  # one small product per camera
            if j > i:
                dirs[i:j] = d_cam[pixel[i:j]] @ R[v]
                points[i:j] = eyes[v] + t[i:j, None] * dirs[i:j]
        normals = caster.face_normals[f]
        bad = ~np.isfinite(normals[:, 0])
        if bad.any():
            normals[bad] = -dirs[bad]
        normals[np.einsum("ij,ij->i", normals, dirs) > 0] *= -1
        return view, pixel, points, normals, caster.face_label[f], f, t / stretch[pixel]

    parts = caster._pinhole(E, size, fov_deg, near, far, threads, after=gather)[2]
    return CameraHits(*(np.concatenate(x) for x in zip(*parts, strict=True)))


# ------------------------------------------------------------------------------------------ camera
def look_at(eye, target, up) -> np.ndarray:
    """(4, 4) world -> camera matrix of a camera at ``eye`` looking at ``target`` (gluLookAt).

    Camera axes: x right, y up (``up`` projected), z backwards (from ``target`` to ``eye``); the
    same matrix as PyBullet's ``computeViewMatrix`` (which returns its transpose, column-major).
    """
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    ns = np.linalg.norm(s)
    if ns < 1e-12:
        raise ValueError("look_at: the up vector is parallel to the viewing direction")
    s /= ns
    u = np.cross(s, f)
    V = np.eye(4)
    V[0, :3], V[1, :3], V[2, :3] = s, u, -f
    V[:3, 3] = -V[:3, :3] @ eye
    return V


def intrinsics(size: int, fov_deg: float) -> np.ndarray:
    """(4,) fx, fy, cx, cy in pixels of a square ``size`` image with field of view ``fov_deg``."""
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
    return np.array([f, f, size / 2, size / 2])


def camera_directions(size: int, fov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Rays through the pixel centres in the camera frame, row-major (row 0 = image top).

    Returns
    -------
    directions : (size * size, 3) float64 unit vectors, camera frame (z < 0 in front)
    stretch : (size * size,) float64, ray length per unit of depth (1 / cos of the off-axis angle):
        a hit at distance t along the ray has depth (-z) t / stretch
    """
    fx, fy, cx, cy = intrinsics(size, fov_deg)
    c = (np.arange(size) + 0.5 - cx) / fx
    r = (np.arange(size) + 0.5 - cy) / fy
    x = np.broadcast_to(c[None, :], (size, size)).ravel()
    y = np.broadcast_to(-r[:, None], (size, size)).ravel()
    d = np.stack([x, y, -np.ones_like(x)], axis=1)
    stretch = np.linalg.norm(d, axis=1)
    return d / stretch[:, None], stretch


def camera_rays(extrinsics: np.ndarray, size: int, fov_deg: float, near: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """World-frame rays through every pixel centre of one or more cameras.

    Parameters
    ----------
    extrinsics : (4, 4) or (V, 4, 4) world -> camera (rigid, e.g. from :func:`look_at`)
    size, fov_deg : square image size in pixels and field of view in degrees
    near : the rays start on the near plane (depth ``near`` in front of the eye), so geometry
        nearer than it is not seen, as with a rasteriser's near clipping plane

    Returns
    -------
    origins : (V, size * size, 3) float64, metres (the eye when ``near`` = 0)
    directions : (V, size * size, 3) float64 unit vectors, world frame; pixel order row-major
    """
    E = np.asarray(extrinsics, np.float64).reshape(-1, 4, 4)
    R, tr = E[:, :3, :3], E[:, :3, 3]
    eyes = -np.einsum("vji,vj->vi", R, tr)  # camera centres: -R^T t
    d_cam, stretch = camera_directions(size, fov_deg)
    dirs = d_cam[None] @ R  # rows: R^T d for each camera
    origins = eyes[:, None, :] + dirs * (near * stretch)[None, :, None]
    return origins, dirs
