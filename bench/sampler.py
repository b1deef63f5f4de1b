"""Sampler benchmark: per-hand speed on the cracker box, and the 35 (object, hand) pairs.

Prints tables and writes JSON. One core per sampling process (``NGDATA_THREADS=1``).

    python bench/sampler.py                      # 5 hands on the cracker box
    python bench/sampler.py --pairs --part 0/2   # half of the 35 pairs (run 0/2 and 1/2 in parallel)
    python bench/sampler.py --merge              # join the parts: sampler_pairs.json + per-hand table
    python bench/sampler.py --pairs --hands allegro   # one hand on the seven objects (sampler_hands_allegro_0of1.json)
    python bench/sampler.py --pairs --objects bleach_cleanser --hands fetch,panda   # any subset of the pairs
    python bench/sampler.py --grid                # grid lookups: the Warp kernel vs the NumPy reference
    python bench/sampler.py --lp                  # the sampler's linear programs: highspy vs scipy's linprog
    python bench/sampler.py --seat --objects cracker_box   # the human seat test, with and without its stop
    python bench/sampler.py --hull                # the human hand's epsilon hulls: Qhull's default vs joggled
    python bench/sampler.py --closing             # auto-grasp per hand: the closing kernel vs its NumPy reference
                                                  # (the plain reference it is tested against, not the old code)

"seconds" is the time to 60 selected grasps: sampling, selection, quality, physics check and writing
(``seconds_with_sheet`` adds the contact sheet, timed on its own as ``seconds_sheet``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("NGDATA_THREADS", "1")

OBJECTS = ["cracker_box", "soup_can", "mustard_bottle", "pudding_box", "gelatin_box", "potted_meat_can",
           "bleach_cleanser"]
HANDS = ["fetch", "panda", "barrett", "allegro", "human"]


def run_pair(obj: str, hand: str, n: int, seed: int, out: Path, seat_max_m: float | None = None,
             adapt_floor: float | None = None, adapt_reward: str | None = None,
             repose_max_m: float | None = None, physics: dict | None = None,
             repose_rounds: int | None = None, seat_order: dict | None = None) -> dict:
    from ngdata.physics import PhysicsSettings
    from ngdata.sample_app import run_sample
    from ngdata.sampler import SamplerSettings

    settings = SamplerSettings()
    if seat_max_m is not None:  # another seat limit for the hands that have a seat test
        settings.seat_max_m = {h: seat_max_m for h in settings.seat_max_m}
    if adapt_floor is not None:  # another adaptation floor for every hand (1: none, the base proposal)
        settings.adapt_floor = {h: adapt_floor for h in HANDS}
    if adapt_reward is not None:
        settings.adapt_reward = adapt_reward
    if repose_max_m is not None:  # re-posing for the hands with a seat test, at this limit (0: none)
        settings.repose_max_m = {h: repose_max_m for h in settings.seat_max_m} if repose_max_m > 0 else {}
    if repose_rounds is not None:
        settings.repose_rounds = repose_rounds
    if seat_order:  # the seat test's order for these hands (epsilon | diverse)
        settings.seat_order = {**settings.seat_order, **seat_order}
    t = time.time()
    try:
        s = run_sample(obj, hand, n, seed, out / obj / hand, settings, PhysicsSettings(**(physics or {})),
                       show_progress=False)
    except Exception as exc:  # a pair that fails is reported, the others still run
        return {"object": obj, "hand": hand, "error": str(exc), "seconds": time.time() - t}
    keys = ("candidates", "accepted", "acceptance_rate", "selected", "epsilon_l1", "epsilon_median",
            "sim_success_rate", "seconds", "seconds_sampling", "seconds_physics", "candidates_per_second", "rejected",
            "balanced_accepted", "balanced_selected", "quality_share", "top_quality_selected")
    r = {"object": obj, "hand": hand, **{k: s[k] for k in keys}}
    r.update({k: s.get(k) for k in ("seat_max_m", "seat_tested", "seated", "seated_selected", "seconds_seat_test",
                                    "seconds_balance_test", "repose_max_m", "reposed_tested", "reposed",
                                    "reposed_selected", "repose_rejected")})
    # seconds to 60 selected grasps: sampled, selected, physics-checked and written; the contact
    # sheet (a picture for people, `sheet=false` skips it) is timed on its own
    r.update(seconds=s["seconds_to_selected"], seconds_sheet=s.get("seconds_sheet"), seconds_with_sheet=s["seconds"])
    r["accepted_per_minute"] = s["accepted"] / max(s["seconds_sampling"], 1e-9) * 60
    r.update(adapt_floor=s["adapt_floor"], adapt_reward=settings.adapt_reward, approach_classes=s["approach_classes"], **spread(out / obj / hand, obj))
    if s.get("seat_max_m"):  # held rates of the selected grasps the squeeze seated and of the others
        import zarr

        g = zarr.open_group(str(out / obj / hand / "grasps.zarr"), mode="r")
        seated, held = g["sim_settle_m"][:] < s["seat_max_m"], g["sim_success"][:].astype(bool)
        r["held_seated"] = float(held[seated].mean()) if seated.any() else None
        r["held_unseated"] = float(held[~seated].mean()) if (~seated).any() else None
    return r


def setting_overrides(items: list[str], settings_cls, flag: str) -> dict:
    """``flag KEY=VALUE`` items as keyword arguments of the dataclass ``settings_cls`` (values parsed
    as YAML); an unknown key or a missing ``=`` is a clear error naming the known keys."""
    import dataclasses

    import yaml

    known = {f.name for f in dataclasses.fields(settings_cls)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in known:
            raise SystemExit(f"{flag} {item!r}: expected KEY=VALUE with KEY one of {sorted(known)}")
        out[key] = yaml.safe_load(value)
    return out


def physics_overrides(items: list[str]) -> dict:
    """``--physics KEY=VALUE`` items as PhysicsSettings keyword arguments."""
    from ngdata.physics import PhysicsSettings

    return setting_overrides(items, PhysicsSettings, "--physics")


def spread(folder: Path, obj_name: str) -> dict:
    """How spread out the selected grasps are: the mean distance from each palm to the nearest other
    one (mm, and the selection's pose distance), and how many approach classes they cover."""
    import numpy as np
    import zarr

    from ngdata.fps import pose_distance
    from ngdata.objects import load_object
    from ngdata.sampler import approach_classes

    g = zarr.open_group(str(folder / "grasps.zarr"), mode="r")
    T = np.asarray(g["T_palm"][:]) if "T_palm" in g else None
    if T is None or len(T) < 2:
        return {}
    gap_mm = np.linalg.norm(T[:, None, :3, 3] - T[None, :, :3, 3], axis=-1)
    np.fill_diagonal(gap_mm, np.inf)
    pose = np.array([pose_distance(T, np.zeros((len(T), 0)), i, 0.05, 0.0) for i in range(len(T))])
    np.fill_diagonal(pose, np.inf)
    axes = load_object(obj_name).mesh.principal_inertia_vectors
    return {"nearest_palm_mm": float(1000 * gap_mm.min(axis=1).mean()), "nearest_pose": float(pose.min(axis=1).mean()),
            "selected_classes": int(len(np.unique(approach_classes(T[:, :3, :3], axes))))}


def _report(out: Path, name: str, rows: list[dict], columns: list[str] | None = None, cells=None) -> None:
    """Print ``rows`` as a Markdown table (``columns``; ``cells(row)`` gives a row's cells as text) and
    write them to ``out / name`` as JSON."""
    if columns:
        print("| " + " | ".join(columns) + " |\n" + "|---" * len(columns) + "|")
        for r in rows:
            print("| " + " | ".join(cells(r)) + " |")
    (out / name).write_text(json.dumps(rows, indent=2))
    print(f"wrote {out / name}")


def table(rows: list[dict]) -> str:
    lines = ["| object | hand | accepted % | epsilon median [q25, q75] | balanced % (accepted / selected) "
             "| sim success % | seconds |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['object']} | {r['hand']} | error: {r['error'][:60]} | | | | {r['seconds']:.0f} |")
            continue
        e = r["epsilon_l1"]
        lines.append(f"| {r['object']} | {r['hand']} | {100 * r['acceptance_rate']:.1f} | {e['median']:.4f} "
                     f"[{e['q25']:.4f}, {e['q75']:.4f}] | {100 * r.get('balanced_accepted', float('nan')):.0f} / "
                     f"{100 * r.get('balanced_selected', float('nan')):.0f} | {100 * (r['sim_success_rate'] or 0):.0f} | "
                     f"{r['seconds']:.0f} |")
    return "\n".join(lines)


def per_hand(rows: list[dict]) -> str:
    """Per hand over the objects: the smallest acceptance, sim success mean [min, max], slowest pair."""
    lines = ["| hand | min accepted % | sim success %, mean [min, max] | max seconds |", "|---|---|---|---|"]
    for h in HANDS:
        rs = [r for r in rows if r["hand"] == h and "error" not in r]
        if not rs:
            continue
        sim = [100 * (r["sim_success_rate"] or 0) for r in rs]
        lines.append(f"| {h} | {min(100 * r['acceptance_rate'] for r in rs):.1f} | {sum(sim) / len(sim):.0f} "
                     f"[{min(sim):.0f}, {max(sim):.0f}] | {max(r['seconds'] for r in rs):.0f} |")
    return "\n".join(lines)


def merge(out: Path) -> None:
    # the 35 pairs' parts, or parts of hand subsets run into the same folder (each pair once)
    parts = sorted(out.glob("sampler_pairs_*of*.json")) + sorted(out.glob("sampler_hands_*of*.json"))
    if not parts:
        raise SystemExit(f"no {out}/sampler_pairs_KofN.json to merge; run --pairs --part K/N first")
    order = {(o, h): i for i, (o, h) in enumerate((o, h) for o in OBJECTS for h in HANDS)}
    rows = sorted((r for p in parts for r in json.loads(p.read_text())), key=lambda r: order[(r["object"], r["hand"])])
    twice = sorted(pair for pair, k in Counter((r["object"], r["hand"]) for r in rows).items() if k > 1)
    if twice:
        raise SystemExit(f"{out}: pairs in more than one part file: {twice}")
    (out / "sampler_pairs.json").write_text(json.dumps(rows, indent=2))
    print(table(rows))
    print()
    print(per_hand(rows))
    print(f"wrote {out / 'sampler_pairs.json'} ({len(rows)} pairs from {len(parts)} parts)")


def grid_lookups(out: Path) -> None:
    """Nanoseconds per point of SDFGrid lookups (Warp kernel) and trilinear_numpy, one run, one core."""
    import numpy as np

    from ngdata.objects import load_object
    from ngdata.sdfgrid import SDFGrid, trilinear_numpy

    obj = load_object("cracker_box")
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.002)
    pts = np.random.default_rng(0).uniform(grid.lo - 0.01, grid.hi + 0.01, (80000, 3))
    grid(pts[:10])  # compile / load the kernel
    rows = []
    for n in (300, 3000, 20000, 80000):
        row = {"points": n}
        for name, fn in (("warp", grid), ("numpy", lambda p: trilinear_numpy(grid, p))):
            reps = max(3, int(4e5 // n))
            t = time.perf_counter()
            for _ in range(reps):
                fn(pts[:n])
            row[f"{name}_ns_per_point"] = (time.perf_counter() - t) / reps / n * 1e9
        row["speedup"] = row["numpy_ns_per_point"] / row["warp_ns_per_point"]
        rows.append(row)
    _report(out, "sampler_grid.json", rows, ["points per call", "Warp ns/point", "NumPy ns/point", "ratio"],
            lambda r: [f"{r['points']}", f"{r['warp_ns_per_point']:.1f}", f"{r['numpy_ns_per_point']:.1f}",
                       f"{r['speedup']:.1f}"])


def closing_kernels(out: Path, hands: list[str], obj: str = "cracker_box", batch: int = 256, reps: int = 3) -> None:
    """Seconds per auto-grasp of one batch of candidates (the same ones both ways, alternating), with
    the Warp closing kernel and with its NumPy reference (every sample's exact ratio, the function the
    kernel is tested against), and how far the joint values differ."""
    import numpy as np

    from ngdata import sampler as S
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.sdfgrid import SDFGrid

    o = load_object(obj)
    s = S.SamplerSettings()
    grid = SDFGrid(o.mesh.vertices, o.mesh.faces, spacing=s.grid_spacing_m, cache=True)
    rows = []
    for hand in hands:
        coarse = load_hand(hand, surface_points=s.approach_points, hull_vertices=True)
        rng = np.random.default_rng(0)
        R, aim, q_pre = S.candidate_poses(o, coarse, batch, rng, s)
        c, status = S.approach(grid, coarse, R, aim, q_pre, o.max_radius_m, s, rng)
        ok = np.flatnonzero(status == 0)
        T = S._palm_to_base(coarse, R[ok], c[ok])
        S.auto_grasp(grid, coarse, T[:4], q_pre[ok][:4], s)  # compile / load the kernels
        secs = {"warp": [], "numpy": []}
        q = {}
        for _ in range(reps):
            for name in secs:
                t = time.perf_counter()
                q[name] = S.auto_grasp(grid, coarse, T, q_pre[ok], s, use_numpy=name == "numpy")
                secs[name].append(time.perf_counter() - t)
        warp, ref = min(secs["warp"]), min(secs["numpy"])
        rows.append({"object": obj, "hand": hand, "candidates": int(len(ok)), "warp_s": warp, "numpy_s": ref,
                     "speedup": ref / warp, "max_joint_difference": float(np.abs(q["warp"] - q["numpy"]).max())})
    _report(out, "sampler_closing.json", rows,
            ["hand", "candidates", "kernels s", "NumPy s", "ratio", "largest joint difference"],
            lambda r: [r["hand"], f"{r['candidates']}", f"{r['warp_s']:.2f}", f"{r['numpy_s']:.2f}",
                       f"{r['speedup']:.1f}x", f"{r['max_joint_difference']:.1e}"])


def linear_programs(out: Path, obj: str = "gelatin_box", hand: str = "human", limit: int = 1500) -> None:
    """Milliseconds per program of ngdata.lp.solve_lp (highspy) and scipy's linprog on the force-closure
    and squeeze-test programs of one sampling run (the first ``limit`` of each kind), with agreement."""
    import numpy as np
    from scipy.optimize import linprog

    import ngdata.lp as lp
    import ngdata.quality as quality
    from ngdata.physics import PhysicsSettings
    from ngdata.sample_app import run_sample
    from ngdata.sampler import SamplerSettings

    recorded = {"closure": [], "squeeze": []}
    solve = lp.solve_lp
    closure_program, squeeze_programs = quality.closure_program, quality.squeeze_programs

    def record_closure(W):
        prog = closure_program(W)
        recorded["closure"].append(prog)
        return prog

    def record_squeeze(*a, **k):
        for prog in squeeze_programs(*a, **k):
            recorded["squeeze"].append(prog)
            yield prog

    quality.closure_program, quality.squeeze_programs = record_closure, record_squeeze
    try:
        run_sample(obj, hand, 60, 0, out / "grasps_lp", SamplerSettings(), PhysicsSettings(enabled=False),
                   sheet=False, show_progress=False)
    finally:
        quality.closure_program, quality.squeeze_programs = closure_program, squeeze_programs

    def with_linprog(c, A_eq=None, b_eq=None, A_ub=None, b_ub=None, lower=0.0, upper=None):
        n = len(c)
        lo = np.broadcast_to(np.asarray(lower, float), (n,))
        hi = np.full(n, np.inf) if upper is None else np.broadcast_to(np.asarray(upper, float), (n,))
        r = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, method="highs",
                    bounds=[(a, b if np.isfinite(b) else None) for a, b in zip(lo, hi, strict=True)])
        return lp.LPResult(r.status == 0, None, r.fun if r.status == 0 else None)

    rows = []
    for kind, progs in recorded.items():
        progs = progs[:limit]
        row = {"object": obj, "hand": hand, "kind": kind, "programs": len(progs),
               "columns_median": int(np.median([len(p["c"]) for p in progs]))}
        answers = {}
        for name, fn in (("highspy", solve), ("linprog", with_linprog)):
            t = time.perf_counter()
            answers[name] = [fn(**p) for p in progs]
            row[f"{name}_ms"] = (time.perf_counter() - t) / max(len(progs), 1) * 1e3
        a, b = answers["highspy"], answers["linprog"]
        row["same_status"] = sum(x.optimal == y.optimal for x, y in zip(a, b, strict=True))
        row["same_objective"] = sum(x.optimal == y.optimal and (not x.optimal or abs(x.fun - y.fun) < 1e-7)
                                    for x, y in zip(a, b, strict=True))
        row["optimal"] = sum(x.optimal for x in a)
        row["ratio"] = row["linprog_ms"] / row["highspy_ms"]
        rows.append(row)
    _report(out, "sampler_lp.json", rows,
            ["programs", "count", "columns (median)", "highspy ms", "linprog ms", "ratio", "same verdict", "optimal"],
            lambda r: [r["kind"], f"{r['programs']}", f"{r['columns_median']}", f"{r['highspy_ms']:.2f}",
                       f"{r['linprog_ms']:.2f}", f"{r['ratio']:.1f}", f"{r['same_status']}", f"{r['optimal']}"])


def seat_stop(out: Path, objects: list[str], hand: str = "human", limit: int = 100) -> None:
    """The seat test with and without its stop at the limit (``GraspSimulator.seat(give_up_m=...)``),
    interleaved grasp by grasp on the same candidates: per object the first ``limit`` of the top
    ``quality_share`` by epsilon of one sampling run's accepted grasps (as ``run_sample`` seats them),
    the seconds each way, and the verdicts that differ."""
    import numpy as np

    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.physics import GraspSimulator, PhysicsSettings
    from ngdata.sample_app import hand_quality_share, hand_seat_limit, seat_candidates
    from ngdata.sampler import SamplerSettings, fill_quality, sample_grasps

    settings, rows = SamplerSettings(), []
    limit_m = hand_seat_limit(settings, hand)
    for obj_name in objects:
        obj = load_object(obj_name)
        grasps = sample_grasps(obj, hand, 60, np.random.default_rng(0), settings).grasps
        fill_quality(grasps, obj.max_radius_m, settings)
        idx = seat_candidates([g.epsilon_l1 for g in grasps], [False] * len(grasps),
                              hand_quality_share(settings, hand))[:limit]
        seconds, seat = {"full": 0.0, "stop": 0.0}, {"full": [], "stop": []}
        with GraspSimulator(obj, load_hand(hand), PhysicsSettings()) as sim:
            for i in idx:
                for name, give_up in (("full", None), ("stop", limit_m)):
                    t = time.perf_counter()
                    seat[name].append(sim.seat(grasps[i].T_base, grasps[i].q, give_up_m=give_up))
                    seconds[name] += time.perf_counter() - t
        full, stop = np.array(seat["full"]), np.array(seat["stop"])
        row = {"object": obj_name, "hand": hand, "seat_max_m": limit_m, "tested": len(idx),
               "seated": int((full < limit_m).sum()), "verdicts_differ": int(((full < limit_m) != (stop < limit_m)).sum()),
               "seated_distance_differs": int((full[full < limit_m] != stop[full < limit_m]).sum()),
               "seconds_full": seconds["full"], "seconds_stop": seconds["stop"],
               "speedup": seconds["full"] / seconds["stop"]}
        rows.append(row)
        print(f"{obj_name:16s} {hand}: {row['tested']} seat tests, {row['seated']} seated; full {row['seconds_full']:.1f} s, "
              f"stopping at {1000 * limit_m:.0f} mm {row['seconds_stop']:.1f} s ({row['speedup']:.2f}x), "
              f"{row['verdicts_differ']} verdicts differ", flush=True)
    _report(out, f"sampler_seat_stop_{'_'.join(objects)}.json", rows)


def hull_options(out: Path, grasps: Path = Path("bench/results/seat/grasps"), hand: str = "human") -> None:
    """Milliseconds per epsilon hull with Qhull's default options and joggled (``QJ``, what
    grasp_quality uses for force-closure grasps), alternating grasp by grasp on the stored grasps of
    ``hand`` on every object, and the largest relative differences of epsilon and volume."""
    import numpy as np
    import zarr

    import ngdata.quality as quality
    from ngdata.objects import load_object
    from ngdata.sampler import SamplerSettings

    s, rows = SamplerSettings(), []
    for obj_name in OBJECTS:
        path = grasps / obj_name / hand / "grasps.zarr"
        if not path.exists():
            continue
        g, obj = zarr.open_group(str(path), mode="r"), load_object(obj_name)
        P, N, nc = g["contact_points"][:], g["contact_normals"][:], g["n_contacts"][:]
        seconds, values = {False: 0.0, True: 0.0}, {False: [], True: []}
        for k in range(len(P)):
            w = quality.contact_wrenches(P[k, :nc[k]], N[k, :nc[k]], np.asarray(obj.mesh.center_mass, float),
                                         obj.max_radius_m, s.friction, s.cone_edges, s.soft_contacts,
                                         s.torsion_m).reshape(-1, 6)
            for joggle in (False, True):
                t = time.perf_counter()
                values[joggle].append(quality._hull_epsilon_volume(w, joggle=joggle)[:2])
                seconds[joggle] += time.perf_counter() - t
        a, b = np.array(values[False]), np.array(values[True])
        rel = np.abs(b - a) / np.maximum(np.abs(a), 1e-300)
        rows.append({"object": obj_name, "hand": hand, "grasps": len(P), "contacts_median": float(np.median(nc)),
                     "default_ms": seconds[False] / len(P) * 1e3, "joggled_ms": seconds[True] / len(P) * 1e3,
                     "speedup": seconds[False] / seconds[True], "epsilon_rel_diff_max": float(rel[:, 0].max()),
                     "volume_rel_diff_max": float(rel[:, 1].max())})
    _report(out, "sampler_hull.json", rows,
            ["object", "grasps", "contacts (median)", "default ms", "QJ ms", "ratio", "epsilon rel. diff.",
             "volume rel. diff."],
            lambda r: [r["object"], f"{r['grasps']}", f"{r['contacts_median']:.0f}", f"{r['default_ms']:.1f}",
                       f"{r['joggled_ms']:.1f}", f"{r['speedup']:.2f}", f"{r['epsilon_rel_diff_max']:.1e}",
                       f"{r['volume_rel_diff_max']:.1e}"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", action="store_true", help="all 35 (object, hand) pairs")
    ap.add_argument("--part", default="0/1", help="K/N: run every N-th pair starting at K")
    ap.add_argument("--n", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--merge", action="store_true", help="join the --part files into sampler_pairs.json")
    ap.add_argument("--grid", action="store_true", help="time the grid lookups (Warp kernel vs NumPy)")
    ap.add_argument("--lp", action="store_true", help="time the linear programs (highspy vs scipy's linprog)")
    ap.add_argument("--seat-max-m", type=float, default=None,
                    help="the seat limit (metres) of the hands with a seat test (default: the settings')")
    ap.add_argument("--adapt-floor", type=float, default=None,
                    help="sampler.adapt_floor for every hand (1: no adaptation; default: the settings')")
    ap.add_argument("--adapt-reward", default=None, help="sampler.adapt_reward: accepted or seated")
    ap.add_argument("--repose-max-m", type=float, default=None,
                    help="sampler.repose_max_m (metres) for the hands with a seat test (0: none; default: the settings')")
    ap.add_argument("--repose-rounds", type=int, default=None, help="sampler.repose_rounds (re-posings per grasp)")
    ap.add_argument("--seat-order", action="append", default=[], metavar="HAND=ORDER",
                    help="sampler.seat_order for a hand: epsilon or diverse (repeatable), e.g. human=diverse")
    ap.add_argument("--physics", action="append", default=[], metavar="KEY=VALUE",
                    help="a physics.* setting for every pair (a YAML value; repeatable), e.g. friction_anchor=true")
    ap.add_argument("--hull", action="store_true", help="the epsilon hull: Qhull's default vs joggled (QJ)")
    ap.add_argument("--seat", action="store_true", help="the seat test with and without its stop at the limit")
    ap.add_argument("--closing", action="store_true", help="auto-grasp: the closing kernels vs their NumPy references")
    ap.add_argument("--hands", default=",".join(HANDS), help="comma-separated subset of the hands")
    ap.add_argument("--objects", default=",".join(OBJECTS), help="comma-separated subset of the objects (--pairs)")
    args = ap.parse_args()
    out = Path(args.out)
    if args.merge:
        merge(out)
        return
    if args.grid:
        grid_lookups(out)
        return
    if args.lp:
        linear_programs(out)
        return
    if args.hull:
        hull_options(out)
        return
    hands = [h for h in HANDS if h in args.hands.split(",")]
    unknown = sorted(set(args.objects.split(",")) - set(OBJECTS)) + sorted(set(args.hands.split(",")) - set(HANDS))
    if unknown:
        raise SystemExit(f"--objects / --hands: unknown {unknown}; objects {OBJECTS}, hands {HANDS}")
    objects = [o for o in OBJECTS if o in args.objects.split(",")]
    if args.closing:
        closing_kernels(out, hands)
        return
    if args.seat:
        seat_stop(out, objects)
        return
    pairs = [(o, h) for o in objects for h in hands] if args.pairs else [("cracker_box", h) for h in hands]
    k, n = (int(x) for x in args.part.split("/"))
    pairs = pairs[k::n]
    rows = []
    physics = physics_overrides(args.physics)
    if bad := [item for item in args.seat_order if "=" not in item]:
        ap.error(f"--seat-order {bad[0]!r}: expected HAND=ORDER, e.g. human=diverse")
    seat_order = dict(item.split("=", 1) for item in args.seat_order)
    if seat_order:  # a bad order stops here, not as an error row per pair
        from ngdata.sample_app import hand_seat_order
        from ngdata.sampler import SamplerSettings

        for hand in seat_order:
            hand_seat_order(SamplerSettings(seat_order=seat_order), hand)
    for obj, hand in pairs:
        r = run_pair(obj, hand, args.n, args.seed, out / "grasps", args.seat_max_m, args.adapt_floor,
                     args.adapt_reward, args.repose_max_m, physics, args.repose_rounds, seat_order)
        rows.append(r)
        print(table([r]).splitlines()[-1], flush=True)
    subset = ("" if hands == HANDS else "_" + "-".join(hands)) + (
        "" if objects == OBJECTS else "_" + "-".join(objects))  # a subset never joins the 35-pair merge
    name = (f"sampler_{'hands' + subset if subset else 'pairs'}_{k}of{n}.json" if args.pairs
            else f"sampler{subset}.json")
    (out / name).write_text(json.dumps(rows, indent=2))
    print(table(rows))
    if not args.pairs:
        print("\n| hand | candidates/s (1 core) | accepted/min | seconds to 60 selected |\n|---|---|---|---|")
        for r in rows:
            if "error" not in r:
                print(f"| {r['hand']} | {r['candidates_per_second']:.0f} | {r['accepted_per_minute']:.0f} | {r['seconds']:.0f} |")
    print(f"wrote {out / name}")


if __name__ == "__main__":
    main()
