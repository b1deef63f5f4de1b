"""Rendering grasp scenes into labelled point clouds (offscreen, no display).

Two entry points:

- :func:`render_views`: the dataset's multi-view clouds. Cameras sit on a Fibonacci sphere around
  the scene's centre (the centre of the bounding box of all meshes, never a hand's base link), all
  looking at it. Each view gives world points (the object frame, metres) labelled by the mesh they
  belong to, with normals facing the camera; all views are fused and voxel-downsampled.
- :func:`render_partial`: one camera's partial cloud of an object standing on a table, with optional
  Gaussian depth noise (the pose-estimation task's observation).

Renderers (``renderer=``):

- ``raster`` (the default of :func:`render_views`): a z-buffer rasteriser in Warp kernels (CPU,
  :meth:`ngdata.raycast.RayCaster.raster_pinhole`). Every triangle is rasterised into the pixels
  whose centre ray passes through it (inclusive edges, so no gaps between neighbours); each pixel
  keeps the nearest face (ties to the lower face index, deterministic), whose plane its ray then
  meets exactly (float64). The same clouds as ``raycast`` but for a tiny fraction of silhouette and
  edge pixels where float rounding decides the other way (tested: >= 99.5 % of the pixels agree on
  hit and label; the points of agreeing pixels to 1e-6 m), and several times faster.
- ``raycast`` (the default of :func:`render_partial`): one ray per pixel centre, cast against all
  meshes at once with :class:`ngdata.raycast.RayCaster` (NVIDIA Warp BVH, CPU). Points are exact
  ray-triangle hits (on the surface to float32 precision) and normals are the geometric normals of
  the faces hit, turned to face the camera. Silhouette pixels are kept: their points and normals
  are as exact as any other. PyBullet is needed by neither.
- ``tiny`` (PyBullet's TinyRenderer, CPU), ``egl`` (PyBullet's hardware renderer, an error where its
  plugin does not load) and ``auto`` (EGL where it loads, else TinyRenderer): a depth buffer and a
  segmentation mask per view, back-projected (:func:`depth_to_world`), normals from central
  differences of the depth image (:func:`image_normals`), silhouette pixels dropped. PyBullet is
  imported only on these paths.

Camera conventions: OpenGL-style view matrices as PyBullet builds them (``ngdata.raycast.look_at``
builds the same); ``intrinsics`` are the pinhole (fx, fy, cx, cy) in pixels of an image ``width x
height``; ``extrinsics`` (V, 4, 4) map world to camera coordinates (x right, y up, z backwards, so
visible points have z < 0).
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

#: The ``renderer=`` names :func:`render_views` and :func:`render_partial` accept (the first is
#: render_views' default; render_partial's is ``raycast``).
RENDERERS = ("raster", "raycast", "tiny", "egl", "auto")


def check_renderer(renderer: str) -> None:
    """An :class:`ngdata.errors.NgDataError` naming the choices unless ``renderer`` is one of :data:`RENDERERS`."""
    if renderer not in RENDERERS:
        from ngdata.errors import NgDataError

        raise NgDataError(f"render.renderer={renderer!r}: use raster, raycast, tiny, egl or auto")


@dataclass
class Views:
    """Fused labelled cloud of a scene and the cameras that saw it."""

    points: np.ndarray  # (N, 3) world frame, metres
    normals: np.ndarray  # (N, 3) unit, facing the camera that saw the point
    labels: np.ndarray  # (N,) index of the mesh each point belongs to
    camera: np.ndarray  # (N,) view index that saw it (the first one after voxel fusion)
    intrinsics: np.ndarray  # (4,) fx, fy, cx, cy in pixels
    extrinsics: np.ndarray  # (V, 4, 4) world -> camera


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (deterministic)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5**0.5) * k
    r = np.sqrt(1 - z**2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def voxel_downsample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices (sorted) of one point per occupied voxel of size ``spacing``: the first in input order."""
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    cols = np.floor(np.ascontiguousarray(np.asarray(points, np.float64).T) / spacing)  # (3, N): fast reductions
    lo = cols.min(axis=1)
    span = (cols.max(axis=1) - lo + 1).astype(np.int64)
    keys = (cols - lo[:, None]).astype(np.int64)
    bits = max(1, (n - 1).bit_length())
    if float(np.prod(span.astype(float))) < 2.0 ** (62 - bits):
        # one integer per voxel, shifted up, with the point's index in the low bits: after one sort,
        # the first entry of each voxel's run holds its first point
        flat = (keys[0] * span[1] + keys[1]) * span[2] + keys[2]
        s = np.sort((flat << bits) | np.arange(n))
        first = np.empty(n, bool)
        first[0] = True
        np.not_equal(s[1:] >> bits, s[:-1] >> bits, out=first[1:])
        return np.sort(s[first] & ((1 << bits) - 1))
    _, first = np.unique(keys.T, axis=0, return_index=True)
    return np.sort(first)


#: Where pixel (row r, column c) samples the image, as offsets added to (c, r) before mapping to
#: NDC (x = 2 (c + dx) / W - 1, y = 1 - 2 (r + dy) / H). OpenGL samples pixel centres; PyBullet's
#: TinyRenderer rasterises at the pixels' lower-left corners (measured: a box's rendered points lie
#: on its surface to 0.0 mm with (0, 1), 1.0-1.7 mm off with centres at 128-160 px).
PIXEL_OFFSETS = {"tiny": (0.0, 1.0), "egl": (0.5, 0.5)}


def depth_to_world(depth: np.ndarray, P: np.ndarray, V: np.ndarray, renderer: str = "tiny") -> np.ndarray:
    """(H, W, 3) world points of a depth buffer (H, W) in [0, 1] rendered by ``renderer`` (tiny | egl).

    ``P`` (4, 4) projection and ``V`` (4, 4) world -> camera, both as column-vector matrices.
    """
    h, w = depth.shape
    dx, dy = PIXEL_OFFSETS[renderer]
    rows, cols = np.mgrid[0:h, 0:w]
    ndc = np.stack([(cols + dx) / w * 2 - 1, 1 - (rows + dy) / h * 2, depth * 2 - 1, np.ones_like(depth)], -1)
    world = ndc.reshape(-1, 4) @ np.linalg.inv(P @ V).T
    return (world[:, :3] / world[:, 3:]).reshape(h, w, 3)


def image_normals(world: np.ndarray, seg: np.ndarray, eye: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals (H, W, 3) from central differences of the world-point image, turned to face ``eye``.

    Returns the normals and a mask (H, W) of pixels whose four neighbours show the same body
    (silhouette pixels have no reliable normal and are dropped by the callers).
    """
    h, w = seg.shape
    valid = np.zeros((h, w), bool)
    s = seg[1:-1, 1:-1]
    valid[1:-1, 1:-1] = ((s >= 0) & (seg[:-2, 1:-1] == s) & (seg[2:, 1:-1] == s)
                         & (seg[1:-1, :-2] == s) & (seg[1:-1, 2:] == s))
    du = np.zeros_like(world)
    dv = np.zeros_like(world)
    du[:, 1:-1] = world[:, 2:] - world[:, :-2]
    dv[1:-1] = world[2:] - world[:-2]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    valid &= norm[..., 0] > 1e-12
    n = n / np.maximum(norm, 1e-12)
    flip = np.einsum("hwk,hwk->hw", n, eye - world) < 0
    n[flip] *= -1
    return n, valid


@contextlib.contextmanager
def _scene(meshes, renderer: str):
    """A PyBullet client holding ``meshes`` as static visual bodies; yields (pb, cid, body->index, flag)."""
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        flag = pb.ER_TINY_RENDERER
        if renderer in ("egl", "auto"):
            flag = _load_egl(pb, cid, required=renderer == "egl")
        body_label = {}
        for i, m in enumerate(meshes):
            vis = pb.createVisualShape(pb.GEOM_MESH, vertices=np.asarray(m.vertices).tolist(),
                                       indices=np.asarray(m.faces).ravel().tolist(), physicsClientId=cid)
            body_label[pb.createMultiBody(baseVisualShapeIndex=vis, physicsClientId=cid)] = i
        yield pb, cid, body_label, flag
    finally:
        pb.disconnect(cid)


def _load_egl(pb, cid, required: bool) -> int:
    """The EGL hardware renderer when its plugin loads, else TinyRenderer (or an error if required)."""
    try:
        import pkgutil

        egl = pkgutil.get_loader("eglRenderer")
        plugin = pb.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=cid) if egl else -1
    except Exception:  # noqa: BLE001 - any failure means no EGL here
        plugin = -1
    if plugin >= 0:
        return pb.ER_BULLET_HARDWARE_OPENGL
    if required:
        from ngdata.errors import NgDataError

        raise NgDataError("render.renderer=egl: the EGL renderer plugin did not load on this machine; "
                          "use render.renderer=tiny (or auto)")
    return pb.ER_TINY_RENDERER


def _label_lookup(seg: np.ndarray, body_label: dict[int, int]) -> np.ndarray:
    lut = np.full(max(body_label) + 2, -1, np.int64)
    for body, label in body_label.items():
        lut[body] = label
    out = np.full(seg.shape, -1, np.int64)
    ok = seg >= 0
    out[ok] = lut[np.minimum(seg[ok], len(lut) - 1)]
    return out


def _fibonacci_cameras(centre: np.ndarray, distance: float, n_views: int):
    """Eyes (V, 3) on a Fibonacci sphere of ``distance`` about ``centre`` and their up vectors (V, 3)."""
    dirs = fibonacci_directions(n_views)
    eyes = centre + distance * dirs
    ups = np.where(np.abs(dirs[:, 2:3]) < 0.99, [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])
    return eyes, ups


def _raycast(meshes, extrinsics: np.ndarray, size: int, fov_deg: float, near: float, far: float,
             method: str = "raycast"):
    """What the cameras see, flattened view by view, pixel by pixel (row-major).

    Returns (points (H, 3) world, normals (H, 3) facing the camera, labels (H,), camera (H,)) for
    the H pixels whose ray hits a surface between the near and the far plane. ``method``: ``raycast``
    (a BVH query per pixel) or ``raster`` (the z-buffer rasteriser, then an exact ray-triangle
    intersection per pixel): see :func:`ngdata.raycast.camera_hits`.
    """
    from ngdata.raycast import RayCaster, camera_hits

    hits = camera_hits(RayCaster(meshes), extrinsics, size, fov_deg, near, far, method=method)
    return hits.points, hits.normals, hits.label, hits.view


def render_views(meshes, n_views: int = 128, size: int = 128, fov_deg: float = 45.0,
                 voxel_m: float | None = 0.002, renderer: str = "raster") -> Views:
    """Render ``meshes`` (list of trimesh, object frame, metres) from ``n_views`` cameras; fuse.

    ``renderer``: ``raster`` (the default: Warp z-buffer, then the exact ray-plane intersection of
    each pixel's ray with its nearest face; CPU; silhouette pixels kept), ``raycast`` (the same
    clouds from one BVH ray query per pixel, slower; they differ on a tiny fraction of edge pixels),
    ``tiny`` (PyBullet's TinyRenderer, CPU), ``egl`` (hardware, error when missing) or ``auto`` (EGL
    where its plugin loads, else TinyRenderer). Points are ordered by view, then pixel (row-major),
    before the voxel fusion keeps the first point of each ``voxel_m`` voxel.
    """
    check_renderer(renderer)
    if n_views < 1 or size < 8:
        raise ValueError(f"render_views: n_views={n_views} must be >= 1 and size={size} >= 8")
    allv = np.concatenate([m.vertices for m in meshes])
    centre = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    radius = float(np.linalg.norm(allv - centre, axis=1).max())
    distance = radius / np.sin(np.radians(fov_deg) / 2) * 1.1
    near, far = max(distance - 1.5 * radius, 1e-3), distance + 1.5 * radius
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
    intrinsics = np.array([f, f, size / 2, size / 2])
    eyes, ups = _fibonacci_cameras(centre, distance, n_views)
    if renderer in ("raster", "raycast"):
        from ngdata.raycast import look_at_batch

        extr = look_at_batch(eyes, centre, ups)
        points, normals, labels, cams = _raycast(meshes, extr, size, fov_deg, near, far, method=renderer)
    else:
        points, normals, labels, cams, extr = _render_views_pybullet(meshes, eyes, ups, centre, size, fov_deg,
                                                                     near, far, renderer)
    if voxel_m and len(points):
        keep = voxel_downsample(points, voxel_m)
        points, normals, labels, cams = points[keep], normals[keep], labels[keep], cams[keep]
    return Views(points, normals, labels, cams, intrinsics, np.asarray(extr).reshape(-1, 4, 4))


def _render_views_pybullet(meshes, eyes, ups, centre, size, fov_deg, near, far, renderer):
    """The depth-buffer path of :func:`render_views` (TinyRenderer or EGL through PyBullet)."""
    pts, nrm, labels, cams, extr = [], [], [], [], []
    with _scene(meshes, renderer) as (pb, cid, body_label, flag):
        proj = pb.computeProjectionMatrixFOV(fov_deg, 1.0, near, far, physicsClientId=cid)
        P = np.asarray(proj).reshape(4, 4).T
        for v, (eye, up) in enumerate(zip(eyes, ups, strict=True)):
            view = pb.computeViewMatrix(eye.tolist(), centre.tolist(), up.tolist(), physicsClientId=cid)
            V = np.asarray(view).reshape(4, 4).T  # world -> camera
            extr.append(V)
            _, _, _, depth, seg = pb.getCameraImage(size, size, view, proj, renderer=flag, physicsClientId=cid)
            seg = _label_lookup(np.asarray(seg).reshape(size, size), body_label)
            if not (seg >= 0).any():
                continue
            world = depth_to_world(np.asarray(depth, np.float64).reshape(size, size), P, V,
                                   "egl" if flag == pb.ER_BULLET_HARDWARE_OPENGL else "tiny")
            normals, valid = image_normals(world, seg, eye)
            pts.append(world[valid])
            nrm.append(normals[valid])
            labels.append(seg[valid])
            cams.append(np.full(int(valid.sum()), v))
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    normals = np.concatenate(nrm) if nrm else np.zeros((0, 3))
    labels = np.concatenate(labels) if labels else np.zeros(0, int)
    cams = np.concatenate(cams) if cams else np.zeros(0, int)
    return points, normals, labels, cams, extr


@dataclass
class PartialCloud:
    """One camera's view of an object on a table (world frame: table top at z = 0, metres)."""

    points: np.ndarray  # (N, 3) object points only (table pixels removed by segmentation)
    intrinsics: np.ndarray  # (4,) fx, fy, cx, cy in pixels
    extrinsics: np.ndarray  # (4, 4) world -> camera
    T_world_object: np.ndarray  # (4, 4) the object's true pose


def render_partial(object_mesh, T_world_object: np.ndarray, camera_distance_m: float = 0.6,
                   elevation_deg: float = 45.0, azimuth_deg: float = 0.0, size: int = 160,
                   fov_deg: float = 45.0, depth_noise_m: float = 0.001, rng: np.random.Generator | None = None,
                   table_size_m: float = 1.0, renderer: str = "raycast", sensor=None) -> PartialCloud:
    """Single-view partial cloud of ``object_mesh`` (object frame) placed at ``T_world_object``.

    A 1 cm thick table of ``table_size_m`` sits below z = 0; the camera looks at the object's centre
    from ``camera_distance_m`` at the given elevation and azimuth. ``depth_noise_m`` is the standard
    deviation of Gaussian noise added along each pixel's ray (0 for a noiseless cloud; ``rng`` seeds it).
    ``renderer`` as in :func:`render_views` (``raycast`` by default here, ``raster`` also accepted;
    points ordered row-major by pixel); table points are removed by their label either way.
    ``sensor``: a :class:`ngdata.sensor.SensorModel` (then ``depth_noise_m`` is unused): the cloud that
    sensor would give (depth- and angle-dependent noise, quantisation, lost and flying pixels, the
    segmentation's leftovers of the table; :func:`ngdata.sensor.observe`); ray-cast renderers only.
    """
    import trimesh

    check_renderer(renderer)
    if depth_noise_m < 0:
        raise ValueError(f"depth_noise_m must be >= 0, got {depth_noise_m}")
    placed = object_mesh.copy()
    placed.apply_transform(np.asarray(T_world_object, float))
    table = trimesh.creation.box(extents=[table_size_m, table_size_m, 0.01])
    table.apply_translation([0, 0, -0.005])
    centre = placed.bounds.mean(axis=0)
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    eye = centre + camera_distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    near, far = 0.05, camera_distance_m + table_size_m
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
    if sensor is not None:
        from ngdata.raycast import RayCaster, camera_hits, look_at
        from ngdata.sensor import observe

        if renderer not in ("raster", "raycast"):
            raise ValueError(f"render_partial: a sensor model needs renderer raster or raycast, not {renderer!r}")
        V = look_at(eye, centre, [0, 0, 1])
        hits = camera_hits(RayCaster([placed, table]), V[None], size, fov_deg, near, far, method=renderer)
        pts = observe(hits, V, size, fov_deg, 0, sensor, rng if rng is not None else np.random.default_rng(0))
        return PartialCloud(pts, np.array([f, f, size / 2, size / 2]), V, np.asarray(T_world_object, float))
    if renderer in ("raster", "raycast"):
        from ngdata.raycast import look_at

        V = look_at(eye, centre, [0, 0, 1])
        world, _, labels, _ = _raycast([placed, table], V[None], size, fov_deg, near, far, method=renderer)
        pts = world[labels == 0]
    else:
        with _scene([placed, table], renderer) as (pb, cid, body_label, flag):
            view = pb.computeViewMatrix(eye.tolist(), centre.tolist(), [0, 0, 1], physicsClientId=cid)
            proj = pb.computeProjectionMatrixFOV(fov_deg, 1.0, near, far, physicsClientId=cid)
            V, P = np.asarray(view).reshape(4, 4).T, np.asarray(proj).reshape(4, 4).T
            _, _, _, depth, seg = pb.getCameraImage(size, size, view, proj, renderer=flag, physicsClientId=cid)
            hardware = flag == pb.ER_BULLET_HARDWARE_OPENGL
        seg = _label_lookup(np.asarray(seg).reshape(size, size), body_label)
        world = depth_to_world(np.asarray(depth, np.float64).reshape(size, size), P, V, "egl" if hardware else "tiny")
        pts = world[seg == 0]
    if depth_noise_m > 0 and len(pts):
        rng = rng if rng is not None else np.random.default_rng(0)
        ray = pts - eye
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        pts = pts + ray * rng.normal(0.0, depth_noise_m, size=(len(pts), 1))
    return PartialCloud(pts, np.array([f, f, size / 2, size / 2]), V, np.asarray(T_world_object, float))
