"""Multi-view rendering of a grasp scene into labelled point clouds (PyBullet, offscreen).

Cameras sit on a Fibonacci sphere around the scene's centre (the centre of the bounding box of
all meshes, never a hand's base link), all looking at it. Each view gives depth and a segmentation
mask; depth is back-projected into world points (the object frame, metres) labelled by the mesh
they belong to, then all views are fused and voxel-downsampled.

Camera conventions: OpenGL-style view matrices as PyBullet builds them; ``intrinsics`` are the
pinhole (fx, fy, cx, cy) in pixels of an image ``width x height``; ``extrinsics`` (V, 4, 4) map
world to camera coordinates (x right, y up, z backwards).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Views:
    """Fused labelled cloud of a scene and the cameras that saw it."""

    points: np.ndarray  # (N, 3) world frame, metres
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
    keys = np.floor(points / spacing).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def render_views(meshes, n_views: int = 128, size: int = 128, fov_deg: float = 45.0,
                 voxel_m: float | None = 0.002) -> Views:
    """Render ``meshes`` (list of trimesh) from ``n_views`` cameras; return the fused cloud."""
    import pybullet as pb

    allv = np.concatenate([m.vertices for m in meshes])
    centre = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    radius = float(np.linalg.norm(allv - centre, axis=1).max())
    distance = radius / np.sin(np.radians(fov_deg) / 2) * 1.1
    near, far = max(distance - 1.5 * radius, 1e-3), distance + 1.5 * radius
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
    intrinsics = np.array([f, f, size / 2, size / 2])
    cid = pb.connect(pb.DIRECT)
    pts, labels, cams, extr = [], [], [], []
    try:
        body_label = {}
        for i, m in enumerate(meshes):
            vis = pb.createVisualShape(pb.GEOM_MESH, vertices=np.asarray(m.vertices).tolist(),
                                       indices=np.asarray(m.faces).ravel().tolist(), physicsClientId=cid)
            body_label[pb.createMultiBody(baseVisualShapeIndex=vis, physicsClientId=cid)] = i
        proj = pb.computeProjectionMatrixFOV(fov_deg, 1.0, near, far, physicsClientId=cid)
        P = np.asarray(proj).reshape(4, 4).T
        for v, d in enumerate(fibonacci_directions(n_views)):
            eye = centre + distance * d
            up = [0, 0, 1] if abs(d[2]) < 0.99 else [0, 1, 0]
            view = pb.computeViewMatrix(eye.tolist(), centre.tolist(), up, physicsClientId=cid)
            V = np.asarray(view).reshape(4, 4).T  # world -> camera
            _, _, _, depth, seg = pb.getCameraImage(size, size, view, proj, renderer=pb.ER_TINY_RENDERER,
                                                    physicsClientId=cid)
            depth = np.asarray(depth, np.float64).reshape(size, size)
            seg = np.asarray(seg).reshape(size, size)
            hit = seg >= 0
            if not hit.any():
                extr.append(V)
                continue
            rows, cols = np.nonzero(hit)
            ndc = np.stack([(cols + 0.5) / size * 2 - 1, 1 - (rows + 0.5) / size * 2,
                            depth[rows, cols] * 2 - 1, np.ones(len(rows))], axis=1)
            world = ndc @ np.linalg.inv(P @ V).T
            world = world[:, :3] / world[:, 3:]
            pts.append(world)
            labels.append(np.array([body_label.get(int(b), -1) for b in seg[rows, cols]]))
            cams.append(np.full(len(rows), v))
            extr.append(V)
    finally:
        pb.disconnect(cid)
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    labels = np.concatenate(labels) if labels else np.zeros(0, int)
    cams = np.concatenate(cams) if cams else np.zeros(0, int)
    if voxel_m and len(points):
        keep = voxel_downsample(points, voxel_m)
        points, labels, cams = points[keep], labels[keep], cams[keep]
    return Views(points, labels, cams, intrinsics, np.array(extr))
