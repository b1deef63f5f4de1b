"""Ray casting and z-buffer rasterisation of labelled triangle meshes (NVIDIA Warp, CPU device).

:class:`RayCaster` concatenates a list of meshes into one Warp BVH, remembering which mesh each
face came from, and casts batches of rays with ``wp.mesh_query_ray`` (one kernel launch per worker
thread, like :class:`ngdata.sdf.SignedDistance`). Hits are exact ray-triangle intersections in
float32 (relative error ~1e-7), so a hit point lies on its triangle to well under a micrometre for
scenes of tens of centimetres.

:meth:`RayCaster.raster_pinhole` finds the same closest hits of pinhole cameras' pixel-centre rays
without the BVH, by rasterising (see :func:`_raster_kernels`): a launch over (view, triangle)
z-buffers every triangle into the pixels whose centre ray passes through it, keeping per pixel the
smallest 64-bit key (float32 depth bits above the face index: the nearest face, ties to the lowest
index, whatever the order), then a launch over (view, pixel) intersects each pixel's ray with its
winning triangle (float32 distance, face). :func:`camera_hits` takes either (``method=``); on the
raster path it rebuilds each hit in float64 where the ray meets its face's plane.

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
        if "pinhole" not in _kernels:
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


#: Views one raster launch covers (its z-buffer, 128 KiB per 128 x 128 view, stays in cache).
RASTER_VIEWS_PER_LAUNCH = 4

#: The z-buffer's "nothing here" key (above every key of a finite positive depth).
_EMPTY_KEY = np.iinfo(np.uint64).max


def _raster_kernels():
    """Warp and the rasteriser's four kernels (vertices, z-buffer, resolve, hits), compiled once.

    They live in their own Warp modules compiled without floating-point contraction
    (``fuse_fp=False``), so a product is rounded the same way wherever it is computed. The first
    three run per chunk of ``n_views`` views starting at view ``v0`` (``lv`` = view - v0), each
    thread looping over the chunk's views (no index division per view). Frames: the caster's offset
    frame (world minus :attr:`RayCaster.offset`, float32, metres) and the camera frame (x right, y
    up, z backwards; depth = -z). Pixel (row r, column c) samples the ray d = (xs[c], ys[r], -1)
    through its centre, as :func:`camera_directions` (unnormalised: z = -1).

    ``vertex_kernel`` (thread = vertex k): for each chunk view, ``cam[k * n_views + lv]`` = R p + T
    (``rotations`` (V,) world -> camera, ``translations`` (V,) for the offset frame) and
    ``box[k * n_views + lv]`` (int32 column min, column max, row min, row max): the pixel centres
    within 1e-3 px of the vertex's projection, rounded outwards (empty but for a vertex on a centre).
    A vertex nearer than ``near`` gets the box ``NEAR`` (its triangles take the clipped path).

    ``zbuffer_kernel`` (thread = face f; ``indices`` are each face's vertices in (x, y, z) order,
    :meth:`RayCaster._raster_indices`): the triangle's pixel box is the union of its vertices' boxes
    (integer min / max) clipped to the image; a triangle with a vertex nearer than ``near`` takes the
    box of the part beyond the near plane (its vertices there and where its edges cross it) and is
    skipped when all of it is nearer. For every pixel of the box, the three edge functions
    g = (p x q) . d of the planes through the eye and the edges, signed by the orientation
    det = a . (b x c), must all be >= 0 (inclusive: an exact test of the pixel's ray against the
    triangle's cone; det = 0, a degenerate triangle or one seen edge-on, is skipped). Each edge's
    p x q is computed as p x (q - p) from its first vertex in (x, y, z) order, so all the triangles
    on an edge get bit-identical values (negated for the ones running the other way) and the
    inclusive test leaves no pixel centre between them; and the rounding is relative to the edge's
    length, not to the distance from the eye. The depth is that of the ray's intersection with the
    triangle's plane, as the object-space barycentric combination (g_bc z_a + g_ca z_b + g_ab z_c) /
    (g_ab + g_bc + g_ca) of the vertices' depths (the same as det / (n . d); with all g >= 0 it stays
    within the triangle's depth range whatever the rounding). Depths outside [near, far] are
    dropped. The key (the depth's float32 bits << 32 | f) is min-ed into
    ``keys[lv * size**2 + pixel]``: the nearest face wins, equal depths go to the lower face index,
    whatever the order. The pixel loop has no data-dependent branch (a pixel outside min-s the empty
    key). Warp's CPU ``atomic_min`` (uint64 is supported) is a plain read-min-write: a launch runs
    its threads one after the other, and concurrent launches must not share ``keys``.

    ``resolve_kernel`` (thread = pixel p): for each chunk view, a pixel with a key gets ``t``, the
    float32 distance from the eye (``eyes`` (V,), offset frame) along its unit ray (``rotations_t``
    (V,) camera -> world, ``pixel_dirs`` (P,) unit, camera frame) to the plane of the face in the
    key's low 32 bits, and that face; one without gets t = inf and face -1 (both written at
    ``(v0 + lv) * P + p``). The key is reset to empty for the next chunk.

    ``hits_kernel`` (thread = hit h of ``rays``, the indices view * P + pixel of the rays with a
    face): see :func:`_raster_hits`. float64, world frame.
    """
    wp = _warp()
    with _LOCK:
        if "zbuffer" not in _kernels:
            opts = {"enable_backward": False, "fuse_fp": False}
            NEAR = wp.constant(-(1 << 30))  # a vertex's pixel box when it is nearer than the near plane

            @wp.kernel(module="unique", module_options=opts)
            def vertex_kernel(
                v0: int,
                points: wp.array(dtype=wp.vec3),
                rotations: wp.array(dtype=wp.mat33),
                translations: wp.array(dtype=wp.vec3),
                fx: float,
                cx: float,
                near: float,
                size: int,
                n_views: int,
                cam: wp.array(dtype=wp.vec3),
                box: wp.array(dtype=wp.vec4i),
            ):
                k = wp.tid()
                x = points[k]
                lim = float(size) + 1.0
                for lv in range(n_views):
                    q = rotations[v0 + lv] @ x + translations[v0 + lv]
                    i = k * n_views + lv
                    cam[i] = q
                    depth = -q[2]
                    if depth < near:
                        box[i] = wp.vec4i(NEAR, NEAR, NEAR, NEAR)
                    else:
                        s = fx / depth
                        u = wp.clamp(q[0] * s + cx - 0.5, -2.0, lim)
                        w = wp.clamp(cx - 0.5 - q[1] * s, -2.0, lim)
                        box[i] = wp.vec4i(int(wp.ceil(u - 1.0e-3)), int(wp.floor(u + 1.0e-3)),
                                          int(wp.ceil(w - 1.0e-3)), int(wp.floor(w + 1.0e-3)))

            @wp.func
            def cover(bb: wp.vec4, q: wp.vec3, depth: float, fx: float, cx: float):
                # grow the box (column min, row min, column max, row max) by the projection of q
                u = q[0] / depth * fx + cx - 0.5
                w = cx - 0.5 - q[1] / depth * fx
                return wp.vec4(wp.min(bb[0], u), wp.min(bb[1], w), wp.max(bb[2], u), wp.max(bb[3], w))

            @wp.func
            def cover_edge(bb: wp.vec4, a: wp.vec3, b: wp.vec3, near: float, fx: float, cx: float):
                # and by where the edge a-b crosses the near plane, if it does
                da = -a[2]
                db = -b[2]
                if (da < near) != (db < near):
                    return cover(bb, wp.lerp(a, b, (near - da) / (db - da)), near, fx, cx)
                return bb

            @wp.func
            def raster_triangle(
                lv: int,
                f: int,
                ia: int,
                ib: int,
                ic: int,
                cam: wp.array(dtype=wp.vec3),
                box: wp.array(dtype=wp.vec4i),
                xs: wp.array(dtype=float),
                ys: wp.array(dtype=float),
                fx: float,
                cx: float,
                near: float,
                far: float,
                keys: wp.array(dtype=wp.uint64),
            ):
                # face f in chunk view lv, its vertices at ia, ib, ic of cam and box
                size = xs.shape[0]
                ba = box[ia]
                bb = box[ib]
                bc = box[ic]
                c0 = wp.min(wp.min(ba[0], bb[0]), bc[0])
                c1 = wp.max(wp.max(ba[1], bb[1]), bc[1])
                r0 = wp.min(wp.min(ba[2], bb[2]), bc[2])
                r1 = wp.max(wp.max(ba[3], bb[3]), bc[3])
                if c0 == NEAR:  # a vertex nearer than the near plane: the box of the part beyond it
                    a = cam[ia]
                    b = cam[ib]
                    c = cam[ic]
                    if wp.max(wp.max(-a[2], -b[2]), -c[2]) < near:
                        return
                    fb = wp.vec4(1.0e30, 1.0e30, -1.0e30, -1.0e30)
                    if -a[2] >= near:
                        fb = cover(fb, a, -a[2], fx, cx)
                    if -b[2] >= near:
                        fb = cover(fb, b, -b[2], fx, cx)
                    if -c[2] >= near:
                        fb = cover(fb, c, -c[2], fx, cx)
                    fb = cover_edge(fb, a, b, near, fx, cx)
                    fb = cover_edge(fb, b, c, near, fx, cx)
                    fb = cover_edge(fb, c, a, near, fx, cx)
                    lim = float(size) + 1.0
                    c0 = int(wp.ceil(wp.clamp(fb[0] - 1.0e-3, -2.0, lim)))
                    c1 = int(wp.floor(wp.clamp(fb[2] + 1.0e-3, -2.0, lim)))
                    r0 = int(wp.ceil(wp.clamp(fb[1] - 1.0e-3, -2.0, lim)))
                    r1 = int(wp.floor(wp.clamp(fb[3] + 1.0e-3, -2.0, lim)))
                c0 = wp.max(c0, 0)
                r0 = wp.max(r0, 0)
                c1 = wp.min(c1, size - 1)
                r1 = wp.min(r1, size - 1)
                if c0 > c1 or r0 > r1:
                    return
                a = cam[ia]
                b = cam[ib]
                c = cam[ic]
                # the vertices come in (x, y, z) order (RayCaster._raster_indices): each edge's plane
                # through the eye, p x q, is computed as p x (q - p) from its first end, the same
                # floats for every triangle on that edge, and with the rounding of the difference
                # of nearby vertices (exact) rather than of p and q (for a ray near the edge of a
                # 1 mm triangle 0.5 m away, 1e-6 of the edge rather than 0.3)
                e0 = wp.cross(a, b - a)
                e1 = wp.cross(b, c - b)
                e2 = -wp.cross(a, c - a)  # c x a
                det = wp.dot(a, e1)
                if det == 0.0:
                    return
                sign = wp.where(det < 0.0, -1.0, 1.0)  # exact: inside is then all edge functions >= 0
                e0 = e0 * sign
                e1 = e1 * sign
                e2 = e2 * sign
                za = -a[2]
                zb = -b[2]
                zc = -c[2]
                low = wp.uint64(f)
                empty = wp.uint64(0xFFFFFFFFFFFFFFFF)
                base = lv * size * size
                r = r0
                col = c0
                y = ys[r]
                for _k in range((c1 - c0 + 1) * (r1 - r0 + 1)):
                    d = wp.vec3(xs[col], y, -1.0)
                    g0 = wp.dot(e0, d)
                    g1 = wp.dot(e1, d)
                    g2 = wp.dot(e2, d)
                    # the ray meets the plane at (g1 a + g2 b + g0 c) / (g0 + g1 + g2): its depth
                    # is a convex combination of the vertices' when inside, whatever the rounding
                    depth = (g1 * za + g2 * zb + g0 * zc) / (g0 + g1 + g2)
                    # inside (all g >= 0) and near <= depth <= far (false for a NaN depth: all g = 0)
                    hit = wp.min(wp.min(g0, g1), g2) >= 0.0 and depth >= near and depth <= far
                    key = (wp.uint64(wp.cast(depth, wp.uint32)) << wp.uint64(32)) | low
                    wp.atomic_min(keys, base + r * size + col, wp.where(hit, key, empty))
                    wrap = col >= c1
                    col = wp.where(wrap, c0, col + 1)
                    r = wp.where(wrap, r + 1, r)
                    y = ys[wp.min(r, size - 1)]

            @wp.kernel(module="unique", module_options=opts)
            def zbuffer_kernel(
                indices: wp.array(dtype=int),
                cam: wp.array(dtype=wp.vec3),
                box: wp.array(dtype=wp.vec4i),
                xs: wp.array(dtype=float),
                ys: wp.array(dtype=float),
                fx: float,
                cx: float,
                near: float,
                far: float,
                n_views: int,
                keys: wp.array(dtype=wp.uint64),
            ):
                f = wp.tid()
                ja = indices[3 * f] * n_views
                jb = indices[3 * f + 1] * n_views
                jc = indices[3 * f + 2] * n_views
                for lv in range(n_views):
                    raster_triangle(lv, f, ja + lv, jb + lv, jc + lv, cam, box, xs, ys, fx, cx, near, far, keys)

            @wp.kernel(module="unique", module_options=opts)
            def resolve_kernel(
                v0: int,
                n_views: int,
                points: wp.array(dtype=wp.vec3),
                indices: wp.array(dtype=int),
                rotations_t: wp.array(dtype=wp.mat33),
                eyes: wp.array(dtype=wp.vec3),
                pixel_dirs: wp.array(dtype=wp.vec3),
                keys: wp.array(dtype=wp.uint64),
                out_t: wp.array(dtype=float),
                out_face: wp.array(dtype=int),
            ):
                p = wp.tid()
                n_pix = pixel_dirs.shape[0]
                empty = wp.uint64(0xFFFFFFFFFFFFFFFF)
                for lv in range(n_views):
                    i = lv * n_pix + p
                    o = v0 * n_pix + i
                    key = keys[i]
                    if key == empty:
                        out_t[o] = wp.inf
                        out_face[o] = -1
                    else:
                        keys[i] = empty
                        v = v0 + lv
                        f = int(key & wp.uint64(0xFFFFFFFF))
                        a = points[indices[3 * f]]
                        b = points[indices[3 * f + 1]]
                        c = points[indices[3 * f + 2]]
                        d = rotations_t[v] @ pixel_dirs[p]
                        n = wp.cross(b - a, c - a)
                        out_t[o] = wp.dot(n, a - eyes[v]) / wp.dot(n, d)
                        out_face[o] = f

            @wp.kernel(module="unique", module_options=opts)
            def hits_kernel(
                start: int,
                rays: wp.array(dtype=int),
                t: wp.array(dtype=float),
                face: wp.array(dtype=int),
                rotations_t: wp.array(dtype=wp.mat33d),
                eyes: wp.array(dtype=wp.vec3d),
                pixel_dirs: wp.array(dtype=wp.vec3d),
                stretch: wp.array(dtype=wp.float64),
                vertices: wp.array(dtype=wp.vec3d),
                indices: wp.array(dtype=int),
                face_normals: wp.array(dtype=wp.vec3d),
                face_label: wp.array(dtype=wp.int64),
                out_view: wp.array(dtype=wp.int64),
                out_pixel: wp.array(dtype=wp.int64),
                out_points: wp.array(dtype=wp.vec3d),
                out_normals: wp.array(dtype=wp.vec3d),
                out_label: wp.array(dtype=wp.int64),
                out_face: wp.array(dtype=wp.int64),
                out_depth: wp.array(dtype=wp.float64),
            ):
                h = wp.tid() + start
                ray = rays[h]
                n_pix = pixel_dirs.shape[0]
                v = ray // n_pix
                p = ray - v * n_pix
                f = face[ray]
                eye = eyes[v]
                d = rotations_t[v] @ pixel_dirs[p]
                n = face_normals[f]
                dist = wp.float64(t[ray])
                if n[0] == n[0]:  # the ray meets the face's plane (float64) here
                    a = vertices[indices[3 * f]]
                    nd = wp.dot(n, d)
                    if nd != wp.float64(0.0):
                        dist = wp.dot(n, a - eye) / nd
                else:  # a degenerate face (hit by float32 rounding): the float32 distance, facing back
                    n = -d
                if wp.dot(n, d) > wp.float64(0.0):
                    n = -n
                out_view[h] = wp.int64(v)
                out_pixel[h] = wp.int64(p)
                out_points[h] = eye + d * dist
                out_normals[h] = n
                out_label[h] = face_label[f]
                out_face[h] = wp.int64(f)
                out_depth[h] = dist / stretch[p]

            with _quiet_stderr():
                for k in (vertex_kernel, zbuffer_kernel, resolve_kernel, hits_kernel):
                    wp.load_module(k.module, device="cpu")
            _kernels["vertex"], _kernels["zbuffer"], _kernels["resolve"] = vertex_kernel, zbuffer_kernel, resolve_kernel
            _kernels["hits"] = hits_kernel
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
        self._bvh = None
        self._wp_faces = None
        self._wp_raster_indices = None

    def _raster_indices(self):
        """(3 F,) wp.int32: each face's vertices in (x, y, z) order of their float32 positions (made once).

        The order (possibly against the winding: the rasteriser does not need it) is a property of
        the positions only, so every triangle on an edge, duplicated vertices included, computes
        that edge from the same end (see :func:`_raster_kernels`).
        """
        if self._wp_raster_indices is None:
            wp = _warp()
            p = self._points.numpy()[self.faces]  # (F, 3 vertices, 3)
            order = np.lexsort((p[..., 2], p[..., 1], p[..., 0]), axis=-1)  # x first, then y, then z
            idx = np.take_along_axis(self.faces, order, axis=1)
            self._wp_raster_indices = wp.array(np.ascontiguousarray(idx.ravel(), np.int32), dtype=int, device="cpu")
        return self._wp_raster_indices

    def _raster_face_arrays(self) -> list:
        """Warp copies (made once) of :attr:`vertices` (V,) vec3d and the faces' indices (3 F,) int32,
        :attr:`face_normals` (F,) vec3d (NaN for degenerate faces) and :attr:`face_label` (F,) int64."""
        if self._wp_faces is None:
            wp = _warp()
            self._wp_faces = [wp.array(np.ascontiguousarray(self.vertices), dtype=wp.vec3d, device="cpu"),
                              self._indices,
                              wp.array(np.ascontiguousarray(self.face_normals), dtype=wp.vec3d, device="cpu"),
                              wp.array(np.ascontiguousarray(self.face_label, np.int64), dtype=wp.int64, device="cpu")]
        return self._wp_faces

    @property
    def _mesh(self):
        """The Warp mesh (BVH) of all faces, built on the first ray query (rasterising needs none)."""
        if self._bvh is None:
            wp = _warp()
            self._bvh = wp.Mesh(points=self._points, indices=self._indices)
        return self._bvh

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


    def raster_pinhole(self, extrinsics: np.ndarray, size: int, fov_deg: float, near: float, far: float,
                       threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`cast_pinhole`'s closest hits, found by z-buffer rasterisation instead of the BVH.

        The same arguments and outputs: ``t`` (V * size**2,) float32, metres from the eye along the
        pixel's unit ray (inf for a miss) and ``face`` (V * size**2,) int32 (-1); ray
        ``v * size**2 + p`` is pixel ``p`` (row-major) of camera ``v``. A pixel sees the nearest
        face whose triangle its centre ray passes through (edges inclusive), between the near and
        the far plane; equal depths go to the lower face index. ``t`` is the intersection of the
        ray with that face's plane (float32). It differs from the ray cast only where float
        rounding decides differently, on a few pixels in a million (on silhouettes and edges). No
        BVH is built. See :func:`_raster_kernels`.
        """
        t, face, _ = self._raster(extrinsics, size, fov_deg, near, far, threads)
        return t, face

    def _raster(self, extrinsics, size, fov_deg, near, far, threads, after=None):
        """:meth:`raster_pinhole`, with ``after(a, b, t, face)`` run per worker range of rays [a, b).

        The views are split into contiguous ranges, one per worker thread (never more threads than
        views); each worker runs the vertex, z-buffer and resolve launches on
        :data:`RASTER_VIEWS_PER_LAUNCH` views at a time with its own buffers (camera-frame vertices
        and boxes, z-buffer), allocated once per call, so no two concurrent launches touch the same
        key. ``after``'s results come back in view order, whatever the number of threads.
        """
        wp, kernels = _raster_kernels()
        E = np.asarray(extrinsics, np.float64).reshape(-1, 4, 4)
        n_views = len(E)
        R, tr = E[:, :3, :3], E[:, :3, 3]
        eyes = -np.einsum("vji,vj->vi", R, tr) - self.offset  # in the offset frame of the vertices
        trans = tr + np.einsum("vij,j->vi", R, self.offset)  # camera = R (x - offset) + trans
        d_cam, _ = camera_directions(size, fov_deg)
        fx, _, cx, _ = intrinsics(size, fov_deg)  # square: fy = fx, cy = cx
        xs = (np.arange(size) + 0.5 - cx) / fx
        ys = -(np.arange(size) + 0.5 - cx) / fx
        n_pix = size * size
        n_faces, n_vertices = len(self.faces), len(self.vertices)
        t = np.empty(n_views * n_pix, np.float32)
        face = np.empty(n_views * n_pix, np.int32)

        def f32(x, dt):
            return wp.array(np.ascontiguousarray(x, np.float32), dtype=dt, device="cpu")

        rot, rot_t, trans_w, eyes_w = (f32(R, wp.mat33), f32(np.transpose(R, (0, 2, 1)), wp.mat33),
                                       f32(trans, wp.vec3), f32(eyes, wp.vec3))
        xs_w, ys_w, dirs_w = f32(xs, float), f32(ys, float), f32(d_cam, wp.vec3)
        out_t = wp.array(t, dtype=float, device="cpu", copy=False)
        out_face = wp.array(face, dtype=int, device="cpu", copy=False)
        raster_indices = self._raster_indices()
        k = max(1, min(threads or default_threads(), n_views))
        bounds = np.linspace(0, n_views, k + 1).astype(int)
        chunk = max(1, int(RASTER_VIEWS_PER_LAUNCH))

        def run(w: int):
            va, vb = int(bounds[w]), int(bounds[w + 1])
            nc = min(chunk, max(vb - va, 1))
            # per worker: the chunk's vertices in the camera frame and projected, and its z-buffer
            # (filled once; the resolve launch empties each key it reads)
            cam = wp.empty(nc * n_vertices, dtype=wp.vec3, device="cpu")
            box = wp.empty(nc * n_vertices, dtype=wp.vec4i, device="cpu")
            keys = wp.array(np.full(nc * n_pix, _EMPTY_KEY, np.uint64), dtype=wp.uint64, device="cpu")
            for v0 in range(va, vb, chunk):
                nv = min(chunk, vb - v0)
                wp.launch(kernels["vertex"], dim=n_vertices, device="cpu",
                          inputs=[v0, self._points, rot, trans_w, float(fx), float(cx), float(near), size, nv, cam, box])
                wp.launch(kernels["zbuffer"], dim=n_faces, device="cpu",
                          inputs=[raster_indices, cam, box, xs_w, ys_w, float(fx), float(cx),
                                  float(near), float(far), nv, keys])
                wp.launch(kernels["resolve"], dim=n_pix, device="cpu",
                          inputs=[v0, nv, self._points, self._indices, rot_t, eyes_w, dirs_w, keys, out_t, out_face])
            return after(va * n_pix, vb * n_pix, t, face) if after is not None else None

        if k == 1:
            parts = [run(0)]
        else:
            with ThreadPoolExecutor(k) as ex:
                parts = list(ex.map(run, range(k)))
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
                threads: int | None = None, method: str = "raycast") -> CameraHits:
    """Everything the cameras see (see :meth:`RayCaster.cast_pinhole` for the arguments).

    ``method``: ``raycast`` (one BVH ray query per pixel, :meth:`RayCaster.cast_pinhole`) or
    ``raster`` (the z-buffer, :meth:`RayCaster.raster_pinhole`; the same hits but for a few pixels
    in a million, on silhouettes and edges, and about 3x faster).

    Ray cast: hit points are rebuilt in float64 from the float32 distances along float64 rays (the
    ray each kernel thread made agrees to ~1e-7 rad). Raster: they are where the float64 ray meets
    the float64 plane of the face (:func:`_raster_hits`). A degenerate face (no area) hit by float
    rounding gets the normal facing straight back along the ray. The result does not depend on the
    number of threads.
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

    if method == "raster":
        t, face, _ = caster._raster(E, size, fov_deg, near, far, threads)
        return _raster_hits(caster, E, t, face, size, fov_deg, threads)
    if method != "raycast":
        raise ValueError(f"camera_hits: method={method!r}, use raycast or raster")
    parts = caster._pinhole(E, size, fov_deg, near, far, threads, after=gather)[2]
    return CameraHits(*(np.concatenate(x) for x in zip(*parts, strict=True)))


def _raster_hits(caster: RayCaster, E: np.ndarray, t: np.ndarray, face: np.ndarray, size: int, fov_deg: float,
                 threads: int | None) -> CameraHits:
    """:class:`CameraHits` of the rays (V * size**2,) with a face (``t`` float32 metres, ``face`` int32).

    The same quantities as :func:`camera_hits`' ray-cast path, computed per hit by one Warp kernel
    in float64 (split across worker threads by contiguous ranges of hits): the point eye + t d where
    the float64 ray d meets the float64 plane of the face (so it lies on the face to float64
    rounding; a degenerate face, reached by float32 rounding, keeps the float32 ``t``), the face's
    normal turned against d (a degenerate face's is -d), the mesh label and the depth t / stretch.
    """
    wp, kernels = _raster_kernels()
    R = E[:, :3, :3]
    eyes = -np.einsum("vji,vj->vi", R, E[:, :3, 3])
    d_cam, stretch = camera_directions(size, fov_deg)
    rays = np.flatnonzero(face >= 0)
    n = len(rays)
    out = CameraHits(np.empty(n, np.int64), np.empty(n, np.int64), np.empty((n, 3)), np.empty((n, 3)),
                     np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n))
    if n == 0:
        return out

    def f64(x, dt):
        return wp.array(np.ascontiguousarray(x, np.float64), dtype=dt, device="cpu")

    def alias(x, dt):
        return wp.array(x, dtype=dt, device="cpu", copy=False)

    i64 = wp.int64
    inputs = [alias(rays.astype(np.int32), int), alias(t, float), alias(face, int),
              f64(np.transpose(R, (0, 2, 1)), wp.mat33d), f64(eyes, wp.vec3d), f64(d_cam, wp.vec3d),
              f64(stretch, wp.float64), *caster._raster_face_arrays(),
              alias(out.view, i64), alias(out.pixel, i64), alias(out.points, wp.vec3d), alias(out.normals, wp.vec3d),
              alias(out.label, i64), alias(out.face, i64), alias(out.depth, wp.float64)]
    k = max(1, min(threads or default_threads(), n // MIN_RAYS_PER_THREAD))
    bounds = np.linspace(0, n, k + 1).astype(int)

    def run(i: int) -> None:
        a, b = int(bounds[i]), int(bounds[i + 1])
        if b > a:
            wp.launch(kernels["hits"], dim=b - a, inputs=[a, *inputs], device="cpu")

    if k == 1:
        run(0)
    else:
        with ThreadPoolExecutor(k) as ex:
            list(ex.map(run, range(k)))
    return out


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


def look_at_batch(eyes, target, ups) -> np.ndarray:
    """(V, 4, 4) :func:`look_at` matrices of cameras at ``eyes`` (V, 3) all looking at ``target`` (3,).

    ``ups`` (V, 3) or (3,). The same float64 operations as :func:`look_at`, batched: the matrices
    are bit for bit those of one :func:`look_at` call per camera (tested), in a fraction of the time.
    """
    eyes = np.asarray(eyes, np.float64).reshape(-1, 3)
    target = np.broadcast_to(np.asarray(target, np.float64), eyes.shape)
    ups = np.broadcast_to(np.asarray(ups, np.float64), eyes.shape)
    f = target - eyes
    f = f / np.sqrt((f * f).sum(axis=1))[:, None]  # np.linalg.norm's sum for a vector of 3
    s = np.cross(f, ups)
    ns = np.sqrt((s * s).sum(axis=1))
    if (ns < 1e-12).any():
        raise ValueError("look_at: the up vector is parallel to the viewing direction")
    s = s / ns[:, None]
    u = np.cross(s, f)
    V = np.zeros((len(eyes), 4, 4))
    V[:, 0, :3], V[:, 1, :3], V[:, 2, :3] = s, u, -f
    V[:, 3, 3] = 1.0
    for i in range(len(eyes)):  # one small product per camera, as look_at does it
        V[i, :3, 3] = -V[i, :3, :3] @ eyes[i]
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
