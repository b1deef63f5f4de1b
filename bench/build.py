"""Dataset-build benchmark: seconds per scene for each stage, SDF sampling against a naive
baseline (trimesh.proximity.signed_distance), and store size per scene.

Runs one hand's scenes of the cracker box at the paper's settings (128 views, 40,000 SDF samples)
in this process (one worker), so per-stage times are clean; grasps come from a tiny sampling run.

    python bench/build.py --out bench/results/build.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="bench/results/build.json")
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--hand", default="barrett")
    args = ap.parse_args()
    import numpy as np
    import trimesh

    from ngdata.build import BuildPlan, run_build
    from ngdata.objects import load_object
    from ngdata.sdf import SignedDistance
    from ngdata.store import store_size_bytes

    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        plan = BuildPlan(out=str(Path(tmp) / "b"), objects=["cracker_box"], hands=[args.hand],
                         grasps_per_hand=args.scenes, train_per_hand=args.scenes - 1, test_per_hand=1)
        plan.build.workers = 1
        t = time.time()
        s = run_build(plan, show_progress=False)
        res["scenes"] = s["scenes"]
        res["seconds_total"] = time.time() - t
        res["seconds_grasp_stage"] = s["seconds_grasps"]
        res["seconds_per_scene"] = {k: v / s["scenes"] for k, v in s["scene_stage_cpu_seconds"].items()}
        res["seconds_per_scene"]["all_scene_stages"] = s["seconds_scenes"] / s["scenes"]
        res["seconds_per_grasp_sampling_and_physics"] = s["seconds_grasps"] / s["scenes"]
        res["store_bytes_per_scene"] = store_size_bytes(Path(s["store"])) / s["scenes"]
    res["scenes_per_minute_per_stage"] = {k: 60 / v for k, v in res["seconds_per_scene"].items() if v > 0}
    # SDF throughput: exact Warp BVH vs trimesh's naive signed distance, same queries
    obj = load_object("cracker_box")
    rng = np.random.default_rng(0)
    q = obj.sample_surface(20000, seed=1)[0] + rng.normal(scale=0.01, size=(20000, 3))
    sd = SignedDistance(obj.mesh.vertices, obj.mesh.faces)
    sd(q[:100])
    t = time.perf_counter()
    ours = sd(q)
    t_ours = time.perf_counter() - t
    qn = q[:1000]
    t = time.perf_counter()
    base = trimesh.proximity.signed_distance(obj.mesh, qn)
    t_base = time.perf_counter() - t
    res["sdf_queries_per_second"] = {"ngdata": len(q) / t_ours, "trimesh": len(qn) / t_base,
                                     "ratio": (len(q) / t_ours) / (len(qn) / t_base),
                                     "max_abs_difference_m": float(np.abs(-base - ours[:1000]).max())}
    for k, v in res["seconds_per_scene"].items():
        print(f"{k:<22} {v:6.2f} s/scene  ({60 / v:.0f} scenes/min on one worker)")
    print(f"grasp sampling + physics: {res['seconds_per_grasp_sampling_and_physics']:.2f} s per selected grasp")
    r = res["sdf_queries_per_second"]
    print(f"SDF: {r['ngdata']:.0f} queries/s vs trimesh {r['trimesh']:.0f} queries/s: {r['ratio']:.0f}x "
          f"(max difference {r['max_abs_difference_m']:.1e} m)")
    print(f"store: {res['store_bytes_per_scene'] / 2**20:.2f} MiB per scene")
    with open(args.out, "w") as f:
        json.dump(res, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
