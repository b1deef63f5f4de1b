"""Geometry benchmark: batched hand posing and object signed-distance throughput.

Prints a table and writes JSON (``--out``). Figures:
- poses/s per hand: ``Hand.pose`` on 1,000 random (T_base, q) with ~2,000 surface points each;
- SDF queries/s on the cracker box: ``ngdata.sdf.SignedDistance`` (exact, BVH built once) against
  ``trimesh.proximity.signed_distance`` on the same points (measured in the same run).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def bench_hands(n_poses: int, points: int, repeats: int) -> dict:
    from ngdata.hands import HAND_NAMES, load_hand

    out = {}
    rng = np.random.default_rng(0)
    for name in HAND_NAMES:
        hand = load_hand(name, surface_points=points)
        q = rng.uniform(hand.lower, hand.upper, (n_poses, hand.dof))
        T = np.tile(np.eye(4), (n_poses, 1, 1))
        T[:, :3, 3] = rng.normal(0, 0.1, (n_poses, 3))
        hand.pose(T[:2], q[:2])  # warm-up
        sec = best_of(lambda: hand.pose(T, q), repeats)  # noqa: B023
        out[name] = {"poses_per_s": n_poses / sec, "points_per_pose": int(len(hand.surface_link_ids)),
                     "seconds_per_1000": sec * 1000 / n_poses}
    return out


def bench_sdf(n_points: int, n_baseline: int, repeats: int) -> dict:
    import trimesh

    from ngdata.objects import load_object
    from ngdata.sdf import SignedDistance

    obj = load_object("cracker_box")
    rng = np.random.default_rng(1)
    lo, hi = obj.mesh.bounds
    uniform = rng.uniform(lo - 0.05, hi + 0.05, (n_points, 3))
    surf, nrm = obj.sample_surface(n_points, seed=2)
    near = surf + rng.normal(0, 0.005, (n_points, 1)) * nrm
    t0 = time.perf_counter()
    sdf = SignedDistance(obj.mesh.vertices, obj.mesh.faces)
    build = time.perf_counter() - t0
    sdf(uniform[:1000])
    res = {"build_s": build, "faces": int(len(obj.mesh.faces))}
    for label, pts in (("uniform", uniform), ("near_surface", near)):
        sec = best_of(lambda: sdf(pts), repeats)  # noqa: B023
        res[f"ours_{label}_per_s"] = n_points / sec
    base = uniform[:n_baseline]
    t0 = time.perf_counter()
    ref = -trimesh.proximity.signed_distance(obj.mesh, base)  # trimesh: positive inside
    res["trimesh_uniform_per_s"] = n_baseline / (time.perf_counter() - t0)
    res["max_abs_diff_m"] = float(np.abs(sdf(base) - ref).max())
    res["speedup_uniform"] = res["ours_uniform_per_s"] / res["trimesh_uniform_per_s"]
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--sdf-points", type=int, default=2_000_000)
    ap.add_argument("--baseline-points", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="bench/results/geometry.json")
    args = ap.parse_args()
    hands = bench_hands(args.poses, args.points, args.repeats)
    sdf = bench_sdf(args.sdf_points, args.baseline_points, args.repeats)
    print(f"{'hand':8s} {'poses/s':>10s} {'points/pose':>12s}")
    for name, r in hands.items():
        print(f"{name:8s} {r['poses_per_s']:10.0f} {r['points_per_pose']:12d}")
    print(f"SDF (cracker box, {sdf['faces']} faces, BVH build {sdf['build_s'] * 1e3:.0f} ms):")
    print(f"  ours uniform      {sdf['ours_uniform_per_s'] / 1e6:8.2f} M queries/s")
    print(f"  ours near-surface {sdf['ours_near_surface_per_s'] / 1e6:8.2f} M queries/s")
    print(f"  trimesh uniform   {sdf['trimesh_uniform_per_s'] / 1e6:8.4f} M queries/s")
    print(f"  speed-up {sdf['speedup_uniform']:.0f}x, max |difference| {sdf['max_abs_diff_m']:.1e} m")
    result = {"machine": {"cpu_count": __import__("os").cpu_count(), "platform": platform.platform()},
              "settings": vars(args), "hands": hands, "sdf": sdf}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
