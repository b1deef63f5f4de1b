"""Rendering benchmark: seconds per scene with render.renderer=tiny, raycast and raster, in one run.

Each scene is what the build's render stage renders (ngdata.build.build_scene): the object's mesh and
a posed hand's link meshes, through ngdata.views.render_views at the build's RenderSettings (128 views
of 128 x 128 pixels, 45 degree field of view, 2 mm voxel fusion). The hand is posed at its "mid"
preset with the palm facing the object from a seeded direction, 1 cm off its surface. The renderers
render every scene in the same run, one after the other (best of ``--repeats``; wall seconds and
this process's CPU seconds), after a warm-up that loads the Warp kernels and PyBullet.
``--threads 2,1`` times the ray caster and the rasteriser with each of those worker-thread counts
(TinyRenderer has one; a build with build.workers=2 on 2 cores gives each worker 1). The stages of
both Warp paths are timed on the last scene (ray caster: BVH build, kernel, gathering the hits;
rasteriser: the vertex, z-buffer and resolve launches, the per-hit kernel; voxel fusion), and the
two are compared pixel by pixel on every scene before fusion (hit or miss, label, face, points).

    python bench/render.py --threads 2,1 --out bench/results/render.json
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


def _cameras(meshes, r):
    """render_views' cameras of ``meshes``: extrinsics (V, 4, 4), near and far (metres)."""
    from ngdata.raycast import look_at_batch
    from ngdata.views import _fibonacci_cameras

    allv = np.concatenate([m.vertices for m in meshes])
    centre = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    radius = float(np.linalg.norm(allv - centre, axis=1).max())
    distance = radius / np.sin(np.radians(r.fov_deg) / 2) * 1.1
    near, far = max(distance - 1.5 * radius, 1e-3), distance + 1.5 * radius
    eyes, ups = _fibonacci_cameras(centre, distance, r.views)
    return look_at_batch(eyes, centre, ups), near, far


def raycast_stages(meshes, r, threads: int) -> dict:
    """Seconds of each stage of render_views(renderer=raycast) on ``meshes`` (one call each)."""
    from ngdata.raycast import RayCaster, camera_hits
    from ngdata.views import voxel_downsample

    out = {}
    t = time.perf_counter()
    E, near, far = _cameras(meshes, r)
    out["cameras_s"] = time.perf_counter() - t
    t = time.perf_counter()
    caster = RayCaster(meshes)
    caster._mesh  # noqa: B018 - the BVH is built on first use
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


def raster_stages(meshes, r, threads: int) -> dict:
    """Seconds of each stage of render_views(renderer=raster) on ``meshes`` (one call each).

    The three raster launches are timed by wrapping ``wp.launch`` (summed over the chunks of views
    and the worker threads, so with several threads they add up to more than the wall time).
    """
    import warp as wp

    from ngdata.raycast import RayCaster, camera_hits
    from ngdata.views import voxel_downsample

    out = {}
    t = time.perf_counter()
    E, near, far = _cameras(meshes, r)
    out["cameras_s"] = time.perf_counter() - t
    t = time.perf_counter()
    caster = RayCaster(meshes)
    caster._raster_indices()
    caster._raster_face_arrays()
    out["caster_s"] = time.perf_counter() - t
    launch, spent = wp.launch, {}

    def timed_launch(kernel, *a, **kw):
        t0 = time.perf_counter()
        launch(kernel, *a, **kw)
        name = next((k for k in ("vertex", "zbuffer", "resolve", "hits") if f"{k}_kernel" in kernel.key), kernel.key)
        spent[name] = spent.get(name, 0.0) + time.perf_counter() - t0

    wp.launch = timed_launch
    try:
        t = time.perf_counter()
        _, face = caster.raster_pinhole(E, r.size, r.fov_deg, near, far, threads=threads)
        out["raster_s"] = time.perf_counter() - t
        out.update({f"{k}_launches_s": v for k, v in spent.items()})
        spent.clear()
        out["rays"], out["hits"] = int(len(face)), int((face >= 0).sum())
        t = time.perf_counter()
        hits = camera_hits(caster, E, r.size, r.fov_deg, near, far, threads=threads, method="raster")
        out["raster_and_hits_s"] = time.perf_counter() - t
        out["hits_kernel_launches_s"] = spent.get("hits", 0.0)
    finally:
        wp.launch = launch
    out["hits_s"] = out["raster_and_hits_s"] - out["raster_s"]
    t = time.perf_counter()
    voxel_downsample(hits.points, r.voxel_m)
    out["voxel_s"] = time.perf_counter() - t
    return out


def agreement(meshes, r) -> dict:
    """Pixel-by-pixel comparison of the rasterised and the ray-cast cameras of one scene, before fusion."""
    from ngdata.raycast import RayCaster, camera_hits

    E, near, far = _cameras(meshes, r)
    caster = RayCaster(meshes)
    n = len(E) * r.size * r.size
    got = {}
    for method in ("raycast", "raster"):
        h = camera_hits(caster, E, r.size, r.fov_deg, near, far, method=method)
        ray = h.view * r.size * r.size + h.pixel
        label, face, points = np.full(n, -1), np.full(n, -1), np.full((n, 3), np.nan)
        label[ray], face[ray], points[ray] = h.label, h.face, h.points
        got[method] = label, face, points
    (lc, fc, pc), (lr, fr, pr) = got["raycast"], got["raster"]
    same = (fc >= 0) & (fc == fr)
    dp = np.linalg.norm(pc[same] - pr[same], axis=1)
    return {"pixels": n, "hits_raycast": int((lc >= 0).sum()), "hits_raster": int((lr >= 0).sum()),
            "hit_or_miss_differ": int(((lc >= 0) != (lr >= 0)).sum()), "label_differ": int((lc != lr).sum()),
            "face_differ": int((fc != fr).sum()), "same_face_points_max_m": float(dp.max()) if len(dp) else 0.0,
            "same_face_points_over_1um": int((dp > 1e-6).sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="cracker_box")
    ap.add_argument("--hands", default="fetch,panda,barrett,allegro,human")
    ap.add_argument("--scenes-per-hand", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", default="", help="Warp thread counts to time (default: the default only)")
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

    warp_paths = ("raycast", "raster")
    render(scenes[0][1][:1], "tiny")  # warm-up: PyBullet, the Warp kernels (compiled or loaded from cache)
    for renderer in warp_paths:
        render(scenes[0][1][:1], renderer)
    load_start = os.getloadavg() if hasattr(os, "getloadavg") else None
    rows = []
    env_threads = os.environ.get("NGDATA_THREADS")
    keys = [f"{w}_{n}t" for w in warp_paths for n in threads]
    try:
        for name, meshes in scenes:
            row = {"scene": name, "meshes": len(meshes), "faces": int(sum(len(m.faces) for m in meshes))}
            w, c, v = timed(lambda: render(meshes, "tiny"), args.repeats)  # noqa: B023
            row["tiny"] = {"wall_s": w, "cpu_s": c, "points": int(len(v.points))}
            for renderer in warp_paths:
                for n in threads:
                    os.environ["NGDATA_THREADS"] = str(n)
                    w, c, v = timed(lambda: render(meshes, renderer), args.repeats)  # noqa: B023
                    row[f"{renderer}_{n}t"] = {"wall_s": w, "cpu_s": c, "points": int(len(v.points))}
            rows.append(row)
            print(f"{name:<24} {row['faces']:>6} faces  tiny {row['tiny']['wall_s']:5.2f} s  " + "  ".join(
                f"{k.replace('_', '/')} {row[k]['wall_s']:5.2f} s ({row['tiny']['wall_s'] / row[k]['wall_s']:.1f}x)"
                for k in keys), flush=True)
        os.environ["NGDATA_THREADS"] = str(threads[0])
        stages = raycast_stages(scenes[-1][1], r, threads[0])
        rstages = raster_stages(scenes[-1][1], r, threads[0])
        agree = {name: agreement(meshes, r) for name, meshes in scenes}
    finally:
        if env_threads is None:
            os.environ.pop("NGDATA_THREADS", None)
        else:
            os.environ["NGDATA_THREADS"] = env_threads
    summary = {"scenes": len(rows), "tiny_wall_s_per_scene": float(np.mean([x["tiny"]["wall_s"] for x in rows])),
               "tiny_cpu_s_per_scene": float(np.mean([x["tiny"]["cpu_s"] for x in rows]))}
    for key in keys:
        summary[f"{key}_wall_s_per_scene"] = float(np.mean([x[key]["wall_s"] for x in rows]))
        summary[f"{key}_cpu_s_per_scene"] = float(np.mean([x[key]["cpu_s"] for x in rows]))
        summary[f"ratio_wall_tiny_over_{key}"] = summary["tiny_wall_s_per_scene"] / summary[f"{key}_wall_s_per_scene"]
        summary[f"ratio_cpu_tiny_over_{key}"] = summary["tiny_cpu_s_per_scene"] / summary[f"{key}_cpu_s_per_scene"]
    for n in threads:
        summary[f"ratio_wall_raycast_over_raster_{n}t"] = (summary[f"raycast_{n}t_wall_s_per_scene"]
                                                           / summary[f"raster_{n}t_wall_s_per_scene"])
    tot = {k: int(sum(a[k] for a in agree.values())) for k in ("pixels", "hits_raycast", "hits_raster",
                                                                 "hit_or_miss_differ", "label_differ", "face_differ",
                                                                 "same_face_points_over_1um")}
    tot["same_face_points_max_m"] = max(a["same_face_points_max_m"] for a in agree.values())
    print(f"mean over {len(rows)} scenes: tiny {summary['tiny_wall_s_per_scene']:.2f} s/scene "
          f"(cpu {summary['tiny_cpu_s_per_scene']:.2f} s)")
    for key in keys:
        print(f"  {key.replace('_', ', ')}: {summary[f'{key}_wall_s_per_scene']:.3f} s/scene "
              f"(cpu {summary[f'{key}_cpu_s_per_scene']:.3f} s): {summary[f'ratio_wall_tiny_over_{key}']:.1f}x "
              f"wall, {summary[f'ratio_cpu_tiny_over_{key}']:.1f}x cpu")
    for label, st in (("raycast", stages), ("raster", rstages)):
        print(f"{label} stages on the last scene: " + ", ".join(
            f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in st.items()))
    print(f"raster vs raycast over {len(agree)} scenes, {tot['pixels']} pixels: hit/miss differ {tot['hit_or_miss_differ']}, "
          f"label differ {tot['label_differ']}, face differ {tot['face_differ']}; same-face points max "
          f"{tot['same_face_points_max_m']:.2e} m, {tot['same_face_points_over_1um']} over 1e-6 m")
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover - not Unix
        load = None
    res = {**run_meta(), "settings": {"views": r.views, "size": r.size, "fov_deg": r.fov_deg, "voxel_m": r.voxel_m,
                                      "repeats": args.repeats, "threads": threads, "seed": args.seed,
                                      "hand_pose": "preset mid, palm facing the object 1 cm off its surface"},
           "load_average_at_start": load_start, "load_average_at_end": load, "summary": summary,
           "raycast_stages_last_scene": stages, "raster_stages_last_scene": rstages,
           "raster_vs_raycast": {"total": tot, "scenes": agree}, "scenes": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
