"""Object-size benchmark: peak memory and time of the stages a build runs on one object, from a
2 cm object to a 1.5 m one.

The object (a YCB mesh, default the mustard bottle, which goes through the ``merge`` repair) is
scaled so that its largest extent is each size, written as an STL file, and put through, in a fresh
subprocess per size (so that each peak RSS is that size's own):

- ``load``: :func:`ngdata.objects.load_object` on the file (read, weld, repair, overlap and sign
  checks, repair deviation);
- ``surface``: the build's surface points (20,000 area-uniform samples and the contact map's 2,048
  farthest-point samples);
- ``sdf``: one scene's worth of exact signed distances (``sdf.num_samples`` points: 95 % near the
  surface, the rest in the bounding sphere);
- ``grid``: the sampler's signed-distance grid (``sampler.grid_spacing_m``, not cached);
- ``candidates``: :func:`ngdata.sampler.sample_grasps` with a small budget (one batch of
  ``--candidates`` candidates) for ``--hand``.

Each stage's peak RSS is measured on its own (``/proc/self/clear_refs`` resets the high-water mark
before each stage; where that is refused, the figure is the process's peak so far). Prints a table
and writes JSON (``--out``), with :func:`bench.meta.run_meta`.

    python bench/object_size.py                       # 1-3 min on two cores
    python bench/object_size.py --sizes 0.02 0.1 --candidates 64
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SIZES = (0.02, 0.05, 0.1, 0.3, 0.6, 1.0, 1.5)
STAGES = ("load", "surface", "sdf", "grid", "candidates")


def _rss_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _reset_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def run_one(obj_name: str, size: float, hand: str, candidates: int, seed: int) -> dict:
    """All stages on one size, in this process."""
    import logging

    import trimesh

    from ngdata.contact import object_point_set
    from ngdata.objects import MAX_EXTENT_M, _ycb_dir, load_object, resolve_ycb
    from ngdata.sampler import SamplerSettings, sample_grasps
    from ngdata.sdf_samples import SDFSettings
    from ngdata.sdfgrid import SDFGrid

    logging.basicConfig(level=logging.WARNING)
    src = trimesh.load(_ycb_dir() / f"{resolve_ycb(obj_name)}.stl", force="mesh", process=False)
    # the largest plausible extent is MAX_EXTENT_M itself: stay a hair inside it
    target = min(size, MAX_EXTENT_M * (1 - 1e-6))
    src.apply_scale(target / float(src.extents.max()))
    out = {"size_m": size, "object": obj_name, "hand": hand, "stages": {}}
    resettable = _reset_peak()
    out["peak_is_per_stage"] = resettable
    out["baseline_rss_mb"] = _rss_mb("VmRSS")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{obj_name}_{size:g}m.stl"
        src.export(path)
        del src

        def stage(name, fn):
            _reset_peak()
            t = time.perf_counter()
            value = fn()
            out["stages"][name] = {"seconds": round(time.perf_counter() - t, 3),
                                   "peak_rss_mb": round(_rss_mb("VmHWM"), 1)}
            return value

        obj = stage("load", lambda: load_object(path))
    out["repair_method"] = obj.repair_method
    out["deviation_max_m"] = obj.deviation_m["max_m"]
    stage("surface", lambda: (obj.sample_surface(20000, seed=seed), object_point_set(obj, 2048, seed=seed)))

    def sdf_samples():
        s = SDFSettings()
        rng = np.random.default_rng(seed)
        n_near = int(s.num_samples * s.near_fraction)
        p, _ = obj.sample_surface(n_near, seed=seed + 1)
        rho = obj.max_radius_m
        near = p + rng.normal(0, s.sigmas[0] * rho, p.shape)
        d = rng.normal(size=(s.num_samples - n_near, 3))
        far = d / np.linalg.norm(d, axis=1, keepdims=True) * rho * rng.uniform(0, 1, (len(d), 1)) ** (1 / 3)
        return obj.signed_distance(np.concatenate([near, far]))

    stage("sdf", sdf_samples)
    settings = SamplerSettings(max_candidates=candidates, batch=candidates, select_balanced=False)
    grid = stage("grid", lambda: SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=settings.grid_spacing_m))
    out["grid"] = {"spacing_m": grid.spacing, "requested_spacing_m": grid.requested_spacing,
                   "nodes": int(np.prod(grid.shape))}
    res = stage("candidates", lambda: sample_grasps(obj, hand, 1, np.random.default_rng(seed), settings, grid=grid))
    out["candidates"] = {"evaluated": int(getattr(res, "candidates", candidates)),
                         "accepted": int(len(getattr(res, "grasps", [])))}
    out["peak_rss_mb"] = round(max(s["peak_rss_mb"] for s in out["stages"].values()), 1)
    out["seconds"] = round(sum(s["seconds"] for s in out["stages"].values()), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="mustard_bottle")
    ap.add_argument("--sizes", type=float, nargs="+", default=list(SIZES))
    ap.add_argument("--hand", default="panda")
    ap.add_argument("--candidates", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "object_size.json"))
    ap.add_argument("--one", type=float, help=argparse.SUPPRESS)  # child: one size, JSON on stdout
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(run_one(args.object, args.one, args.hand, args.candidates, args.seed)))
        return
    sys.path.insert(0, str(ROOT))
    from bench.meta import run_meta

    rows = []
    for size in args.sizes:
        cmd = [sys.executable, __file__, "--one", repr(size), "--object", args.object, "--hand", args.hand,
               "--candidates", str(args.candidates), "--seed", str(args.seed)]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        if proc.returncode != 0:
            raise SystemExit(f"size {size} m failed:\n{proc.stderr[-3000:]}")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        row["subprocess_seconds"] = round(time.perf_counter() - t, 2)
        rows.append(row)
        st = row["stages"]
        print(f"{size:6.3g} m  peak {row['peak_rss_mb']:7.1f} MB  "
              + "  ".join(f"{k} {st[k]['seconds']:6.2f}s/{st[k]['peak_rss_mb']:.0f}MB" for k in STAGES)
              + f"  grid {row['grid']['nodes'] / 1e6:.2f}M nodes @ {row['grid']['spacing_m'] * 1e3:.2f} mm", flush=True)
    result = {"meta": run_meta(), "object": args.object, "hand": args.hand, "candidates": args.candidates,
              "threads": os.environ.get("NGDATA_THREADS"), "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
