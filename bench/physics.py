"""Physics-check benchmark: the PyBullet verdicts of the sampler benchmark's stored grasps, re-run.

Sampling and selection do not depend on the physics engine's collision shapes, so the grasps that
``bench/sampler.py --pairs`` stored under ``bench/results/grasps/<object>/<hand>/`` are re-checked
as they are: per pair the held rate, the verdicts that changed against the stored ones, and the
seconds on one core. ``--tolerances 0,0.001`` times the same grasps with full hulls (0) and thinned
hulls in one run, for a ratio measured on one machine state; ``--controllers impedance,position``
checks them with both finger controllers in one run; ``--rest off,on`` with and without the stop at
rest (``physics.stop_at_rest``), pair by pair; ``--iterations 50,10`` and ``--residuals 1e-7,1e-4``
with other Bullet contact-solver settings (``physics.solver_iterations``, ``physics.solver_residual``);
``--rates 240,120`` at other step rates (``physics.timestep_s``, with ``physics.link_inertia_kgm2``
scaled by the timestep squared, so the impedance fingers stay as stable); ``--breaking 0.02,0.005``
with other Bullet contact breaking thresholds (``physics.contact_breaking_m``); ``--jitter 0,0.1,0.5``
with every hand base moved that many millimetres in a random direction (seeded per pair), for how
often a verdict flips under a pose change far below anything the sampler resolves; ``--fits 0,0.001``
with the object colliding as the 3 x 3 x 3 grid's pieces (0) and as pieces fitted to 1 mm
(``physics.object_fit_m``); ``--anchors off,on`` without and with Bullet's friction anchors
(``physics.friction_anchor``).
Every row also counts the verdicts that differ from the pair's first setting in the same run.
``--grasps`` reads another benchmark's grasps and ``--range a:b`` checks only grasps a to b-1 of
each pair.

    python bench/physics.py                                   # every stored pair, current settings
    python bench/physics.py --hands allegro --tolerances 0,0.001
    python bench/physics.py --controllers impedance,position --out bench/results/physics_controllers.json
    python bench/physics.py --grasps bench/results/seat/grasps --objects mustard_bottle --range 15:45 \
        --rest off,on --out bench/results/physics_rest.json
    python bench/physics.py --grasps bench/results/seat/grasps --range 0:15 --iterations 50,20,10 \
        --out bench/results/solver/physics_iter.json
    python bench/physics.py --hands human --grasps bench/results/adapt/new/grasps --jitter 0,0.1,0.5 \
        --out bench/results/jitter/human.json
    python bench/physics.py --grasps bench/results/fitted/new/grasps --fits 0,0.001 --range 0:15
    python bench/physics.py --grasps bench/results/repose/on/grasps --hands fetch,panda,barrett,allegro \
        --range 0:15 --anchors off,on --part 0/2 --out bench/results/anchor/physics_0of2.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NGDATA_THREADS", "1")

GRASPS = Path("bench/results/grasps")


def check_pair(obj_name: str, hand_name: str, tolerance: float, controller: str, rest: bool = True,
               grasps: Path = GRASPS, span: slice = slice(None), iterations: int | None = None,
               residual: float | None = None, rate_hz: float | None = None, breaking: float | None = None,
               jitter_m: float = 0.0, fit_m: float | None = None, anchor: bool | None = None) -> dict:
    import numpy as np
    import zarr

    import ngdata.physics as physics
    from ngdata.hands.specs import load_hand
    from ngdata.objects import load_object

    physics.HULL_TOLERANCE_M = tolerance
    g = zarr.open_group(str(grasps / obj_name / hand_name / "grasps.zarr"), mode="r")
    obj, hand = load_object(obj_name), load_hand(hand_name)
    folder = Path(tempfile.mkdtemp(prefix=f"ngdata-bench-urdf-{tolerance:g}-"))
    cached = physics.cached_hand_urdf
    physics.cached_hand_urdf = lambda h: physics.hand_urdf(h, folder)  # this tolerance's own link pieces
    try:
        t = time.time()
        solver = {k: v for k, v in (("solver_iterations", iterations), ("solver_residual", residual),
                                    ("contact_breaking_m", breaking), ("object_fit_m", fit_m),
                                    ("friction_anchor", anchor)) if v is not None}
        if rate_hz is not None:  # another step rate; the links' inertia keeps sqrt(K / I) dt (stability)
            base = physics.PhysicsSettings()
            solver["timestep_s"] = 1.0 / rate_hz
            solver["link_inertia_kgm2"] = base.link_inertia_kgm2 * (solver["timestep_s"] / base.timestep_s) ** 2
        settings = physics.PhysicsSettings(controller=controller, stop_at_rest=rest, **solver)  # checked settings
        with physics.GraspSimulator(obj, hand, settings) as sim:
            t_setup = time.time() - t
            held, settle, disp, rested = [], [], [], []
            rng = np.random.default_rng(0)  # the same directions for every setting of the pair
            for T, q in zip(g["T_base"][span], g["q"][span], strict=True):
                step = rng.normal(size=3)
                T = np.array(T, float)
                T[:3, 3] += jitter_m * step / np.linalg.norm(step)
                ok, d = sim.check(T, q)
                held.append(ok)
                disp.append(d)
                settle.append(sim.last_settle_m)
                rested.append(sim.last_rest_s)
            held, disp, rested = np.array(held), np.array(disp), np.array(rested)
        seconds = time.time() - t
    finally:
        physics.cached_hand_urdf = cached
    stored = np.asarray(g["sim_success"][span], bool)
    both = held & stored  # held either way: how far the stored displacement is from this one
    stored_disp = np.asarray(g["sim_displacement_m"][span], float)
    ran = np.isfinite(disp)  # the tests run (a check ends at its first drop)
    return {"object": obj_name, "hand": hand_name, "hull_tolerance_m": tolerance, "controller": controller,
            "stop_at_rest": rest, "solver_iterations": settings.solver_iterations,
            "solver_residual": settings.solver_residual, "rate_hz": 1.0 / settings.timestep_s,
            "contact_breaking_m": settings.contact_breaking_m, "jitter_m": jitter_m, "object_fit_m": settings.object_fit_m,
            "friction_anchor": settings.friction_anchor, "link_inertia_kgm2": settings.link_inertia_kgm2, "grasps": int(len(held)), "first_grasp": span.start or 0,
            "settle_median_mm": float(np.median(settle) * 1e3),
            "sim_success_rate": float(held.mean()), "stored_sim_success_rate": float(stored.mean()),
            "changed": int((held != stored).sum()),
            "displacement_change_max_mm": float(np.abs(disp[both] - stored_disp[both]).max() * 1e3) if both.any()
            else None,
            "tests_ended_at_rest": float(np.isfinite(rested).sum() / max(ran.sum(), 1)),
            "held": held.astype(int).tolist(), "displacement_m": np.where(np.isfinite(disp), disp, -1).tolist(),
            "seconds": seconds, "seconds_setup": t_setup}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hands", default="fetch,panda,barrett,allegro,human")
    ap.add_argument("--objects", default=None, help="comma-separated (default: every stored object)")
    ap.add_argument("--tolerances", default=None, help="comma-separated metres (default: the module's)")
    ap.add_argument("--controllers", default=None, help="comma-separated finger controllers (default: the settings')")
    ap.add_argument("--rest", default="on", help="comma-separated stop at rest settings: on, off")
    ap.add_argument("--iterations", default=None, help="comma-separated solver iterations (default: the settings')")
    ap.add_argument("--residuals", default=None, help="comma-separated solver residual thresholds (default: the settings')")
    ap.add_argument("--rates", default=None, help="comma-separated physics steps per second (default: the settings'); "
                    "the links' inertia scales with the square of the timestep, for the same stability")
    ap.add_argument("--breaking", default=None, help="comma-separated contact breaking thresholds, metres "
                    "(default: the settings')")
    ap.add_argument("--jitter", default="0", help="comma-separated millimetres: each hand base moved that far in a "
                    "random direction (seeded) before its check")
    ap.add_argument("--fits", default=None, help="comma-separated object fits, metres (physics.object_fit_m; 0: the "
                    "grid of physics.object_cells; default: the settings')")
    ap.add_argument("--anchors", default=None, help="comma-separated friction anchor settings: off, on "
                    "(physics.friction_anchor; default: the settings')")
    ap.add_argument("--grasps", default=str(GRASPS), help="folder of <object>/<hand>/grasps.zarr")
    ap.add_argument("--range", default=":", help="a:b, the grasps of each pair to check (default: all)")
    ap.add_argument("--part", default="0/1", help="i/k: every k-th pair from the i-th, to run k processes side by side")
    ap.add_argument("--out", default="bench/results/physics_pairs.json")
    a = ap.parse_args()
    import numpy as np

    import ngdata.physics as physics

    tolerances = [float(x) for x in a.tolerances.split(",")] if a.tolerances else [physics.HULL_TOLERANCE_M]
    controllers = a.controllers.split(",") if a.controllers else [physics.PhysicsSettings().controller]
    grasps = Path(a.grasps)
    rests = [{"on": True, "off": False}[x] for x in a.rest.split(",")]
    iterations = ([int(x) for x in a.iterations.split(",")] if a.iterations
                  else [physics.PhysicsSettings().solver_iterations])
    residuals = ([float(x) for x in a.residuals.split(",")] if a.residuals
                 else [physics.PhysicsSettings().solver_residual])
    rates = [float(x) for x in a.rates.split(",")] if a.rates else [1.0 / physics.PhysicsSettings().timestep_s]
    breakings = ([float(x) for x in a.breaking.split(",")] if a.breaking
                 else [physics.PhysicsSettings().contact_breaking_m])
    jitters = [float(x) / 1000 for x in a.jitter.split(",")]
    fits = [float(x) for x in a.fits.split(",")] if a.fits else [physics.PhysicsSettings().object_fit_m]
    anchors = ([{"on": True, "off": False}[x] for x in a.anchors.split(",")] if a.anchors
               else [physics.PhysicsSettings().friction_anchor])
    lo, hi = a.range.split(":")
    span = slice(int(lo) if lo else None, int(hi) if hi else None)
    objects = a.objects.split(",") if a.objects else sorted(p.name for p in grasps.iterdir() if p.is_dir())
    part, parts = (int(x) for x in a.part.split("/"))
    pairs = [(obj, hand) for obj in objects for hand in a.hands.split(",")
             if (grasps / obj / hand / "grasps.zarr").exists()][part::parts]
    rows = []
    for obj, hand in pairs:
        for tol, controller, rest, it, res, hz, br, jit, fit, anc in itertools.product(
                tolerances, controllers, rests, iterations, residuals, rates, breakings, jitters, fits, anchors):
            r = check_pair(obj, hand, tol, controller, rest, grasps, span, it, res, hz, br, jit, fit, anc)
            first = next((x for x in rows if (x["object"], x["hand"]) == (obj, hand)), r)
            r["changed_vs_first_setting"] = int(np.sum(np.array(r["held"]) != np.array(first["held"])))
            r["speedup_vs_first_setting"] = first["seconds"] / r["seconds"]
            both = (np.array(r["held"]) & np.array(first["held"])).astype(bool)
            r["displacement_change_vs_first_max_mm"] = (float(np.abs(np.array(r["displacement_m"])[both] - np.array(
                first["displacement_m"])[both]).max() * 1e3) if both.any() else None)
            rows.append(r)
            print(f"{obj:16s} {hand:8s} {controller:9s} tol {tol * 1e3:.1f} mm rest "
                  f"{'on ' if rest else 'off'} iterations {it} residual {res:g} {hz:g} Hz: held {r['sim_success_rate']:.2f} (stored "
                  f"{r['stored_sim_success_rate']:.2f}, {r['changed']} changed) settle "
                  f"{r['settle_median_mm']:.1f} mm, breaking {br * 1e3:g} mm, jitter {jit * 1e3:g} mm, fit {fit * 1e3:g} mm, "
                  f"anchors {'on' if anc else 'off'}, {r['tests_ended_at_rest']:.0%} of tests ended at rest, "
                  f"{r['seconds']:.1f} s ({r['speedup_vs_first_setting']:.2f}x and {r['changed_vs_first_setting']} "
                  "verdicts changed against the first setting)", flush=True)
    if len(tolerances) > 1:
        base = {(r["object"], r["hand"], r["controller"]): r["seconds"] for r in rows
                if r["hull_tolerance_m"] == tolerances[0]}
        for r in rows:
            r["speedup_vs_first_tolerance"] = base[(r["object"], r["hand"], r["controller"])] / r["seconds"]
    if len(rests) > 1:  # the same run's seconds against the first rest setting's
        key = ("object", "hand", "controller", "hull_tolerance_m")
        base = {tuple(r[k] for k in key): r["seconds"] for r in rows if r["stop_at_rest"] == rests[0]}
        for r in rows:
            r["speedup_vs_first_rest"] = base[tuple(r[k] for k in key)] / r["seconds"]
        for rest in rests[1:]:
            sub = [r for r in rows if r["stop_at_rest"] == rest]
            print(f"rest {'on' if rest else 'off'}: {sum(r['seconds'] for r in sub):.0f} s against "
                  f"{sum(base.values()):.0f} s, speed-up per pair "
                  f"{min(r['speedup_vs_first_rest'] for r in sub):.2f}-{max(r['speedup_vs_first_rest'] for r in sub):.2f}x, "
                  f"{sum(r['changed'] for r in sub)} verdicts changed")
    for name, values in (("solver_iterations", iterations), ("solver_residual", residuals), ("rate_hz", rates),
                         ("contact_breaking_m", breakings), ("jitter_m", jitters), ("object_fit_m", fits),
                         ("friction_anchor", anchors)):
        for v in values[1:]:
            sub = [r for r in rows if r[name] == v]
            base = [r for r in rows if r[name] == values[0]]
            for hand in a.hands.split(","):
                h = [r for r in sub if r["hand"] == hand]
                b = [r for r in base if r["hand"] == hand]
                if h:
                    print(f"{name} {v:g} against {values[0]:g}, {hand:8s}: {sum(r['seconds'] for r in b):.0f} s -> "
                          f"{sum(r['seconds'] for r in h):.0f} s, {sum(r['changed_vs_first_setting'] for r in h)} "
                          f"of {sum(r['grasps'] for r in h)} verdicts changed")
    for controller, rest, jit, fit, anc in itertools.product(controllers, rests, jitters, fits, anchors):
        for hand in a.hands.split(","):
            held_rates = [r["sim_success_rate"] for r in rows if r["hand"] == hand and r["controller"] == controller
                          and r["stop_at_rest"] == rest and r["jitter_m"] == jit and r["object_fit_m"] == fit
                          and r["friction_anchor"] == anc]
            if held_rates:
                print(f"{hand:8s} {controller:9s} rest {'on ' if rest else 'off'} jitter {jit * 1e3:g} mm "
                      f"fit {fit * 1e3:g} mm anchors {'on' if anc else 'off'} held mean "
                      f"{np.mean(held_rates):.2f} [min {min(held_rates):.2f}, max {max(held_rates):.2f}] over "
                      f"{len(held_rates)} objects")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"tolerances": tolerances, "controllers": controllers, "rest": rests,
                                       "solver_iterations": iterations, "solver_residuals": residuals,
                                       "rates_hz": rates, "contact_breaking_m": breakings, "jitter_m": jitters,
                                       "object_fit_m": fits, "friction_anchor": anchors,
                                       "grasps": str(grasps), "range": a.range, "pairs": rows},
                                      indent=2))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
