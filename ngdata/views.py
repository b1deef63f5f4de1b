"""Rendering grasp scenes into labelled point clouds (PyBullet, offscreen).

Two entry points:

- :func:`render_views`: the dataset's multi-view clouds. Cameras sit on a Fibonacci sphere around
  the scene's centre (the centre of the bounding box of all meshes, never a hand's base link), all
  looking at it. Each view gives depth and a segmentation mask; depth is back-projected into world
  points (the object frame, metres) labelled by the mesh they belong to, with normals from the depth
  image, then all views are fused and voxel-downsampled.
- :func:`render_partial`: one camera's partial cloud of an object standing on a table, with optional
  Gaussian depth noise (the pose-estimation task's observation).

Camera conventions: OpenGL-style view matrices as PyBullet builds them; ``intrinsics`` are the
pinhole (fx, fy, cx, cy) in pixels of an image ``width x height``; ``extrinsics`` (V, 4, 4) map
world to camera coordinates (x right, y up, z backwards, so visible points have z < 0).
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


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
    """Indices of one point per occupied voxel of size ``spacing`` (the first in input order)."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    keys = np.floor(points / spacing).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    if np.prod(span.astype(float)) < 2**62:  # one integer per voxel: a 1-D unique (much faster)
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        _, first = np.unique(flat, return_index=True)
    else:
        _, first = np.unique(keys, axis=0, return_index=True)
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


def render_views(meshes, n_views: int = 128, size: int = 128, fov_deg: float = 45.0,
                 voxel_m: float | None = 0.002, renderer: str = "tiny") -> Views:
    """Render ``meshes`` (list of trimesh, object frame, metres) from ``n_views`` cameras; fuse.

    ``renderer``: ``tiny`` (TinyRenderer, CPU, default), ``egl`` (hardware, error when missing) or
    ``auto`` (EGL where its plugin loads).
    """
    if n_views < 1 or size < 8:
        raise ValueError(f"render_views: n_views={n_views} must be >= 1 and size={size} >= 8")
    allv = np.concatenate([m.vertices for m in meshes])
    centre = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    radius = float(np.linalg.norm(allv - centre, axis=1).max())
    distance = radius / np.sin(np.radians(fov_deg) / 2) * 1.1
    near, far = max(distance - 1.5 * radius, 1e-3), distance + 1.5 * radius
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
    intrinsics = np.array([f, f, size / 2, size / 2])
    pts, nrm, labels, cams, extr = [], [], [], [], []
    with _scene(meshes, renderer) as (pb, cid, body_label, flag):
        proj = pb.computeProjectionMatrixFOV(fov_deg, 1.0, near, far, physicsClientId=cid)
        P = np.asarray(proj).reshape(4, 4).T
        for v, d in enumerate(fibonacci_directions(n_views)):
            eye = centre + distance * d
            up = [0, 0, 1] if abs(d[2]) < 0.99 else [0, 1, 0]
            view = pb.computeViewMatrix(eye.tolist(), centre.tolist(), up, physicsClientId=cid)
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
    if voxel_m and len(points):
        keep = voxel_downsample(points, voxel_m)
        points, normals, labels, cams = points[keep], normals[keep], labels[keep], cams[keep]
    return Views(points, normals, labels, cams, intrinsics, np.array(extr).reshape(-1, 4, 4))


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
                   table_size_m: float = 1.0) -> PartialCloud:
    """Single-view partial cloud of ``object_mesh`` (object frame) placed at ``T_world_object``.

    A 1 cm thick table of ``table_size_m`` sits below z = 0; the camera looks at the object's centre
    from ``camera_distance_m`` at the given elevation and azimuth. ``depth_noise_m`` is the standard
    deviation of Gaussian noise added along each pixel's ray (0 for a noiseless cloud; ``rng`` seeds it).
    """
    import trimesh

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
    with _scene([placed, table], "tiny") as (pb, cid, body_label, flag):
        view = pb.computeViewMatrix(eye.tolist(), centre.tolist(), [0, 0, 1], physicsClientId=cid)
        proj = pb.computeProjectionMatrixFOV(fov_deg, 1.0, near, far, physicsClientId=cid)
        V, P = np.asarray(view).reshape(4, 4).T, np.asarray(proj).reshape(4, 4).T
        _, _, _, depth, seg = pb.getCameraImage(size, size, view, proj, renderer=flag, physicsClientId=cid)
    seg = _label_lookup(np.asarray(seg).reshape(size, size), body_label)
    world = depth_to_world(np.asarray(depth, np.float64).reshape(size, size), P, V, "tiny")
    pts = world[seg == 0]
    if depth_noise_m > 0 and len(pts):
        rng = rng if rng is not None else np.random.default_rng(0)
        ray = pts - eye
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        pts = pts + ray * rng.normal(0.0, depth_noise_m, size=(len(pts), 1))
    return PartialCloud(pts, np.array([f, f, size / 2, size / 2]), V, np.asarray(T_world_object, float))
