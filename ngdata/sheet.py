"""Contact sheets: every selected grasp (object + posed hand) in one picture, to judge at a glance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ngdata.render import hand_scene, render, save_png


def view_direction(hand, T_base) -> np.ndarray:
    """A camera direction beside the grasp's approach axis (so fingers and object both show)."""
    T_palm = np.asarray(T_base) @ hand.T_base_palm
    z, x = T_palm[:3, 2], T_palm[:3, 0]
    return -0.6 * z + 0.8 * x + np.array([0, 0, 0.3])


def grasp_view(obj, hand, T_base, q, size: int = 220, direction=None) -> np.ndarray:
    """One grasp, seen from ``direction`` (object frame; default: :func:`view_direction`)."""
    direction = view_direction(hand, T_base) if direction is None else np.asarray(direction, float)
    return render(hand_scene(hand, q, T_base, obj), size=size, direction=direction)


def _label(tile: np.ndarray, text: str, ok: bool | None) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(tile)
    draw = ImageDraw.Draw(im)
    colour = (0, 0, 0) if ok is None else ((0, 130, 0) if ok else (200, 0, 0))
    draw.text((4, 4), text, fill=colour)
    return np.asarray(im)


def grasp_sheet(obj, hand, grasps, path: str | Path, columns: int = 8, size: int = 200) -> Path:
    """A grid of grasp views labelled by index, epsilon and the physics verdict."""
    tiles = []
    for k, g in enumerate(grasps):
        ok = getattr(g, "sim_success", None)
        tag = "" if ok is None else (" held" if ok else " dropped")
        tiles.append(_label(grasp_view(obj, hand, g.T_base, g.q, size), f"#{k} eps {g.epsilon_l1:.3f}{tag}", ok))
    blank = np.full_like(tiles[0], 255)
    while len(tiles) % columns:
        tiles.append(blank)
    rows = [np.concatenate(tiles[r:r + columns], axis=1) for r in range(0, len(tiles), columns)]
    return save_png(np.concatenate(rows, axis=0), path)
