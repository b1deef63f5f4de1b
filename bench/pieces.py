"""Object collision pieces: how closely the grid's and the fitted pieces follow each YCB object.

PyBullet collides a moving body as the union of convex hulls, which covers the object and bulges
past its concave parts; a finger that touches the true surface there meets the compound first.
Per object: the pieces of the 3 x 3 x 3 grid (``physics.object_fit_m=0``) and of the fit
(``ngdata.watertight.fitted_pieces``, 1 mm and the settings' piece cap), each thinned as the
simulator uses them, and how deep 4,000 seeded points of the object's surface (not the fit's own
samples) lie inside each compound: 90th and 99th percentile and maximum, in millimetres. Also the
fit's seconds, uncached.

    python bench/pieces.py                          # the seven YCB objects -> bench/results/pieces.json
    python bench/pieces.py --objects gelatin_box --fit-m 0.0015 --max-pieces 16
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

OBJECTS = ["cracker_box", "soup_can", "mustard_bottle", "pudding_box", "gelatin_box", "potted_meat_can",
           "bleach_cleanser"]


def bulge_mm(pieces, points) -> dict:
    """Percentiles of how deep ``points`` (N, 3) lie inside the union of ``pieces`` (mm)."""
    import numpy as np

    from ngdata.watertight import hull_depths

    d = 1e3 * np.stack([hull_depths(h, points) for h in pieces]).max(0)
    return {"p90_mm": float(np.percentile(d, 90)), "p99_mm": float(np.percentile(d, 99)), "max_mm": float(d.max())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--fit-m", type=float, default=1e-3, help="physics.object_fit_m, metres (> 0)")
    ap.add_argument("--max-pieces", type=int, default=None, help="physics.object_max_pieces (default: the settings')")
    ap.add_argument("--out", default="bench/results/pieces.json")
    a = ap.parse_args()
    import trimesh

    import ngdata.physics as physics
    from ngdata.objects import load_object
    from ngdata.watertight import fitted_pieces, simplify_hull

    base = physics.PhysicsSettings()
    fit_m = a.fit_m
    if not fit_m > 0:
        raise SystemExit(f"--fit-m {fit_m}: must be a distance > 0 (metres)")
    cap = base.object_max_pieces if a.max_pieces is None else a.max_pieces
    rows = []
    for name in a.objects.split(","):
        mesh = load_object(name).mesh
        points, _ = trimesh.sample.sample_surface(mesh, 4000, seed=1)
        grid = physics.object_pieces(mesh, physics.PhysicsSettings(object_fit_m=0))
        t = time.perf_counter()
        fitted = fitted_pieces(mesh, fit_m, max_pieces=cap)
        seconds = time.perf_counter() - t
        fitted = [simplify_hull(p, physics.HULL_TOLERANCE_M) for p in fitted]
        row = {"object": name, "grid_pieces": len(grid), "grid": bulge_mm(grid, points), "fitted_pieces": len(fitted),
               "fitted": bulge_mm(fitted, points), "fit_seconds": seconds}
        rows.append(row)
        g, f = row["grid"], row["fitted"]
        print(f"{name:16s} grid {len(grid):2d} pieces: p90 {g['p90_mm']:.2f} p99 {g['p99_mm']:.2f} max {g['max_mm']:.1f} mm"
              f" | fitted ({fit_m * 1e3:g} mm, cap {cap}) {len(fitted):2d} pieces: p90 {f['p90_mm']:.2f} "
              f"p99 {f['p99_mm']:.2f} max {f['max_mm']:.1f} mm, {seconds:.1f} s", flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"object_fit_m": fit_m, "object_max_pieces": cap, "objects": rows}, indent=2))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
