"""Offscreen pictures of meshes (no display needed).

``render`` makes one view, ``render_views`` lays out several views of a scene in one image;
``save_png`` writes it. Renderers (``renderer=``):

- ``raycast`` (the default): one ray per pixel centre (:mod:`ngdata.raycast`, Warp, CPU); each pixel
  takes the colour of the mesh it sees, shaded ``AMBIENT + DIFFUSE * max(0, n . l)`` with ``n`` the
  geometric normal of the face hit (turned to the camera: flat shading, two-sided) and ``l`` the unit
  vector from the scene's centre to the eye (a light at the camera); a colour's alpha blends it over
  the white background. No PyBullet needed.
- ``tiny``: PyBullet's TinyRenderer (smooth vertex normals, its own lighting), which owns a PyBullet
  client for the duration of a call; PyBullet is imported only then.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import numpy as np
import trimesh

log = logging.getLogger(__name__)

#: ``renderer=`` names of :func:`render` (the first is the default).
RENDERERS = ("raycast", "tiny")
#: Lambert shading of the ray-cast pictures: ambient share and diffuse share (they sum to 1).
AMBIENT, DIFFUSE = 0.35, 0.65

PALETTE = {
    "object": (0.85, 0.62, 0.35, 1.0),
    "hand": (0.35, 0.55, 0.85, 1.0),
    "palm": (0.55, 0.58, 0.62, 1.0),
}


def link_colours(n: int) -> list[tuple[float, float, float, float]]:
    """``n`` distinct colours for hand links (tab20-like)."""
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    no_grey = [i for i in range(20) if i not in (14, 15)]
    return [tuple(cmap(no_grey[i % len(no_grey)])) for i in range(n)]


@contextlib.contextmanager
def _client():
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        yield pb, cid
    finally:
        pb.disconnect(cid)


def look_at_view(centre, radius: float, azimuth_deg: float, elevation_deg: float, fov_deg: float = 40.0):
    """Camera eye position (3,) that frames a sphere of ``radius`` about ``centre``."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    distance = radius / np.sin(np.radians(fov_deg) / 2) * 1.05
    return np.asarray(centre) + distance * direction


def render(meshes: list[tuple[trimesh.Trimesh, tuple]], azimuth_deg: float = 45.0, elevation_deg: float = 25.0,
           size: int = 320, fov_deg: float = 40.0, direction=None, renderer: str = "raycast") -> np.ndarray:
    """One view (size, size, 3) uint8 of coloured meshes, camera aimed at their common centre.

    ``meshes``: (mesh, RGBA in [0, 1]) pairs, one frame, any unit. The camera sits at
    ``azimuth_deg``/``elevation_deg`` about the centre, or along the unit vector ``direction``
    (centre -> camera) when given. ``renderer``: ``raycast`` (default) or ``tiny`` (module docstring).
    """
    if renderer not in RENDERERS:
        from ngdata.errors import NgDataError

        raise NgDataError(f"renderer={renderer!r}: use raycast or tiny")
    allv = np.concatenate([m.vertices for m, _ in meshes])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(float(np.linalg.norm(allv - centre, axis=1).max()), 1e-3)
    if direction is not None:
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        elevation_deg = float(np.degrees(np.arcsin(np.clip(d[2], -1, 1))))
        azimuth_deg = float(np.degrees(np.arctan2(d[1], d[0])))
    eye = look_at_view(centre, radius, azimuth_deg, elevation_deg, fov_deg)
    up = [0, 0, 1] if abs(elevation_deg) < 80 else [0, 1, 0]
    dist = float(np.linalg.norm(eye - centre))
    near, far = max(dist - 2 * radius, 1e-3), dist + 2 * radius
    if renderer == "raycast":
        return _raycast_picture(meshes, eye, centre, up, size, fov_deg, near, far)
    with _client() as (pb, cid):
        for mesh, rgba in meshes:
            vis = pb.createVisualShape(
                pb.GEOM_MESH,
                vertices=np.asarray(mesh.vertices, float).tolist(),
                indices=np.asarray(mesh.faces, int).ravel().tolist(),
                normals=np.asarray(mesh.vertex_normals, float).tolist(),
                rgbaColor=list(rgba),
                physicsClientId=cid,
            )
            pb.createMultiBody(baseVisualShapeIndex=vis, physicsClientId=cid)
        view = pb.computeViewMatrix(eye.tolist(), centre.tolist(), up, physicsClientId=cid)
        proj = pb.computeProjectionMatrixFOV(fov_deg, 1.0, near, far, physicsClientId=cid)
        _, _, rgb, _, _ = pb.getCameraImage(
            size, size, view, proj, renderer=pb.ER_TINY_RENDERER, lightDirection=(eye - centre).tolist(),
            shadow=0, physicsClientId=cid,
        )
    return np.asarray(rgb, np.uint8).reshape(size, size, 4)[..., :3]


def _raycast_picture(meshes, eye, centre, up, size: int, fov_deg: float, near: float, far: float) -> np.ndarray:
    """The ``raycast`` picture (size, size, 3) uint8: flat Lambert shading, white background."""
    from ngdata.raycast import RayCaster, camera_hits, look_at

    hits = camera_hits(RayCaster([m for m, _ in meshes]), look_at(eye, centre, up), size, fov_deg, near, far)
    light = (eye - centre) / np.linalg.norm(eye - centre)
    shade = AMBIENT + DIFFUSE * np.clip(hits.normals @ light, 0.0, None)
    rgba = np.array([tuple(c) + (1.0,) * (4 - len(c)) for _, c in meshes], float)[hits.label]
    alpha = rgba[:, 3:4]
    colour = alpha * rgba[:, :3] * shade[:, None] + (1.0 - alpha)  # over white
    image = np.full((size * size, 3), 255, np.uint8)
    image[hits.pixel] = np.clip(np.rint(colour * 255), 0, 255).astype(np.uint8)
    return image.reshape(size, size, 3)


def render_views(meshes, views=((45, 25), (135, 25), (-90, 80), (0, 0)), size: int = 320,
                 title: str | None = None, renderer: str = "raycast") -> np.ndarray:
    """Views side by side (size, len(views) * size, 3) uint8, optional title strip on top."""
    tiles = [render(meshes, az, el, size, renderer=renderer) for az, el in views]
    image = np.concatenate(tiles, axis=1)
    if title:
        from PIL import Image, ImageDraw

        strip = Image.new("RGB", (image.shape[1], 28), (255, 255, 255))
        ImageDraw.Draw(strip).text((8, 8), title, fill=(0, 0, 0))
        image = np.concatenate([np.asarray(strip), image], axis=0)
    return image


def save_png(image: np.ndarray, path: str | Path) -> Path:
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)
    return path


def hand_scene(hand, q, T_base=None, obj=None) -> list[tuple[trimesh.Trimesh, tuple]]:
    """Meshes of a posed hand (a colour per link, palm grey) and optionally an object."""
    T_base = np.eye(4) if T_base is None else T_base
    posed = hand.link_meshes_posed(T_base, q)
    colours = link_colours(len(posed))
    scene = [(m, PALETTE["palm"] if name in hand.palm_links else colours[i]) for i, (name, m) in enumerate(posed.items())]
    if obj is not None:
        scene.append((obj.mesh, PALETTE["object"]))
    return scene
