"""Rendering benchmark: seconds per scene with render.renderer=tiny and render.renderer=raycast.

Each scene is what the build's render stage renders (ngdata.build.build_scene): the object's mesh and
a posed hand's link meshes, through ngdata.views.render_views at the build's RenderSettings (128 views
of 128 x 128 pixels, 45 degree field of view, 2 mm voxel fusion). The hand is posed at its "mid"
preset with the palm facing the object from a seeded direction, 1 cm off its surface. Both
renderers render every scene in the same run, one after the other (best of ``--repeats``; wall
seconds and this process's CPU seconds), after a warm-up that loads the Warp kernels and PyBullet.
``--threads 2,1`` also times the ray caster with each of those worker-thread counts (TinyRenderer
has one; a build with build.workers=2 on 2 cores gives each worker 1). The ray caster's stages
(BVH build, kernel, gathering the hits, voxel fusion) are timed on the last scene.

    python bench/render.py --out bench/results/render.json
    python bench/render.py --hands barrett --scenes-per-hand 1 --repeats 1   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def posed_scene(obj, hand, direction: np.ndarray, roll: float) -> list:
    """[object mesh, *link meshes] with the hand's palm (+z) facing the object along ``direction``."""
    c = obj.mesh.bounds.mean(axis=0)
    z = np.asarray(direction, float) / np.linalg.norm(direction)  # palm +z: towards the object
    reach = float(np.max((obj.mesh.vertices - c) @ -z))  # the object's extent towards the hand
    x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    x, y = np.cos(roll) * x + np.sin(roll) * y, -np.sin(roll) * x + np.cos(roll) * y
    T_palm = np.eye(4)
    T_palm[:3, :3] = np.stack([x, y, z], axis=1)
    T_palm[:3, 3] = c - z * (reach + 0.01)
    links = hand.link_meshes_posed(T_palm @ np.linalg.inv(hand.T_base_palm), hand.preset("mid"))
    return [obj.mesh, *links.values()]


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """Best wall and CPU seconds of ``repeats`` calls, and the last result."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return min(wall), min(cpu), out


def raycast_stages(meshes, r, threads: int) -> dict:
    """Seconds of each stage of render_views(renderer=raycast) on ``meshes`` (one call each)."""
    from ngdata.raycast import RayCaster, camera_hits, look_at
    from ngdata.views import _fibonacci_cameras, voxel_downsample

    allv = np.concatenate([m.vertices for m in meshes])
    centre = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    radius = float(np.linalg.norm(allv - centre, axis=1).max())
    distance = radius / np.sin(np.radians(r.fov_deg) / 2) * 1.1
    near, far = max(distance - 1.5 * radius, 1e-3), distance + 1.5 * radius
    out = {}
    t = time.perf_counter()
    eyes, ups = _fibonacci_cameras(centre, distance, r.views)
    E = np.stack([look_at(e, centre, u) for e, u in zip(eyes, ups, strict=True)])
    out["cameras_s"] = time.perf_counter() - t
    t = time.perf_counter()
    caster = RayCaster(meshes)
    out["bvh_build_s"] = time.perf_counter() - t
    t = time.perf_counter()
    _, face = caster.cast_pinhole(E, r.size, r.fov_deg, near, far, threads=threads)
    out["kernel_only_s"] = time.perf_counter() - t
    out["rays"], out["hits"] = int(len(face)), int((face >= 0).sum())
    t = time.perf_counter()
    hits = camera_hits(caster, E, r.size, r.fov_deg, near, far, threads=threads)
    out["kernel_and_gather_s"] = time.perf_counter() - t
    out["gather_s"] = out["kernel_and_gather_s"] - out["kernel_only_s"]
    t = time.perf_counter()
    voxel_downsample(hits.points, r.voxel_m)
    out["voxel_s"] = time.perf_counter() - t
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="cracker_box")
    ap.add_argument("--hands", default="fetch,panda,barrett,allegro,human")
    ap.add_argument("--scenes-per-hand", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", default="", help="ray-caster thread counts to time (default: the default only)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench/results/render.json")
    args = ap.parse_args()
    from meta import run_meta

    from ngdata.build import RenderSettings
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.sdf import default_threads
    from ngdata.views import render_views

    r = RenderSettings()
    threads = [int(t) for t in args.threads.split(",") if t] or [default_threads()]
    rng = np.random.default_rng(args.seed)
    scenes = []
    for oname in args.objects.split(","):
        obj = load_object(oname)
        for hname in args.hands.split(","):
            hand = load_hand(hname)
            for k in range(args.scenes_per_hand):
                d = rng.normal(size=3)
                scenes.append((f"{oname}/{hname}/{k}", posed_scene(obj, hand, d, float(rng.uniform(0, 2 * np.pi)))))

    def render(meshes, renderer):
        return render_views(meshes, n_views=r.views, size=r.size, fov_deg=r.fov_deg, voxel_m=r.voxel_m,
                            renderer=renderer)

    render(scenes[0][1][:1], "tiny")  # warm-up: PyBullet, the Warp kernels (compiled or loaded from cache)
    render(scenes[0][1][:1], "raycast")
    rows = []
    env_threads = os.environ.get("NGDATA_THREADS")
    try:
        for name, meshes in scenes:
            row = {"scene": name, "meshes": len(meshes), "faces": int(sum(len(m.faces) for m in meshes))}
            w, c, v = timed(lambda: render(meshes, "tiny"), args.repeats)  # noqa: B023
            row["tiny"] = {"wall_s": w, "cpu_s": c, "points": int(len(v.points))}
            for n in threads:
                os.environ["NGDATA_THREADS"] = str(n)
                w, c, v = timed(lambda: render(meshes, "raycast"), args.repeats)  # noqa: B023
                row[f"raycast_{n}t"] = {"wall_s": w, "cpu_s": c, "points": int(len(v.points))}
            rows.append(row)
            print(f"{name:<24} {row['faces']:>6} faces  tiny {row['tiny']['wall_s']:5.2f} s  " + "  ".join(
                f"raycast/{n}t {row[f'raycast_{n}t']['wall_s']:5.2f} s "
                f"({row['tiny']['wall_s'] / row[f'raycast_{n}t']['wall_s']:.1f}x)" for n in threads), flush=True)
        os.environ["NGDATA_THREADS"] = str(threads[0])
        stages = raycast_stages(scenes[-1][1], r, threads[0])
    finally:
        if env_threads is None:
            os.environ.pop("NGDATA_THREADS", None)
        else:
            os.environ["NGDATA_THREADS"] = env_threads
    summary = {"scenes": len(rows), "tiny_wall_s_per_scene": float(np.mean([x["tiny"]["wall_s"] for x in rows])),
               "tiny_cpu_s_per_scene": float(np.mean([x["tiny"]["cpu_s"] for x in rows]))}
    for n in threads:
        key = f"raycast_{n}t"
        summary[f"{key}_wall_s_per_scene"] = float(np.mean([x[key]["wall_s"] for x in rows]))
        summary[f"{key}_cpu_s_per_scene"] = float(np.mean([x[key]["cpu_s"] for x in rows]))
        summary[f"ratio_wall_tiny_over_{key}"] = summary["tiny_wall_s_per_scene"] / summary[f"{key}_wall_s_per_scene"]
        summary[f"ratio_cpu_tiny_over_{key}"] = summary["tiny_cpu_s_per_scene"] / summary[f"{key}_cpu_s_per_scene"]
    print(f"mean over {len(rows)} scenes: tiny {summary['tiny_wall_s_per_scene']:.2f} s/scene "
          f"(cpu {summary['tiny_cpu_s_per_scene']:.2f} s)")
    for n in threads:
        key = f"raycast_{n}t"
        print(f"  raycast, {n} thread(s): {summary[f'{key}_wall_s_per_scene']:.2f} s/scene "
              f"(cpu {summary[f'{key}_cpu_s_per_scene']:.2f} s): {summary[f'ratio_wall_tiny_over_{key}']:.1f}x "
              f"wall, {summary[f'ratio_cpu_tiny_over_{key}']:.1f}x cpu")
    print("raycast stages on the last scene: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                                           for k, v in stages.items()))
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover - not Unix
        load = None
    res = {**run_meta(), "settings": {"views": r.views, "size": r.size, "fov_deg": r.fov_deg, "voxel_m": r.voxel_m,
                                      "repeats": args.repeats, "threads": threads, "seed": args.seed,
                                      "hand_pose": "preset mid, palm facing the object 1 cm off its surface"},
           "load_average_at_end": load, "summary": summary, "raycast_stages_last_scene": stages, "scenes": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
