"""Physics-check benchmark: the PyBullet verdicts of the sampler benchmark's stored grasps, re-run.

Sampling and selection do not depend on the physics engine's collision shapes, so the grasps that
``bench/sampler.py --pairs`` stored under ``bench/results/grasps/<object>/<hand>/`` are re-checked
as they are: per pair the held rate, the verdicts that changed against the stored ones, and the
seconds on one core. ``--tolerances 0,0.001`` times the same grasps with full hulls (0) and thinned
hulls in one run, for a ratio measured on one machine state; ``--controllers impedance,position``
checks them with both finger controllers in one run.

    python bench/physics.py                                   # every stored pair, current settings
    python bench/physics.py --hands allegro --tolerances 0,0.001
    python bench/physics.py --controllers impedance,position --out bench/results/physics_controllers.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NGDATA_THREADS", "1")

GRASPS = Path("bench/results/grasps")


def check_pair(obj_name: str, hand_name: str, tolerance: float, controller: str) -> dict:
    import numpy as np
    import zarr

    import ngdata.physics as physics
    from ngdata.hands.specs import load_hand
    from ngdata.objects import load_object

    physics.HULL_TOLERANCE_M = tolerance
    g = zarr.open_group(str(GRASPS / obj_name / hand_name / "grasps.zarr"), mode="r")
    obj, hand = load_object(obj_name), load_hand(hand_name)
    folder = Path(tempfile.mkdtemp(prefix=f"ngdata-bench-urdf-{tolerance:g}-"))
    cached = physics.cached_hand_urdf
    physics.cached_hand_urdf = lambda h: physics.hand_urdf(h, folder)  # this tolerance's own link pieces
    try:
        t = time.time()
        with physics.GraspSimulator(obj, hand, physics.PhysicsSettings(controller=controller)) as sim:
            t_setup = time.time() - t
            held, settle = [], []
            for T, q in zip(g["T_base"][:], g["q"][:], strict=True):
                held.append(sim.check(T, q)[0])
                settle.append(sim.last_settle_m)
            held = np.array(held)
        seconds = time.time() - t
    finally:
        physics.cached_hand_urdf = cached
    stored = np.asarray(g["sim_success"][:], bool)
    return {"object": obj_name, "hand": hand_name, "hull_tolerance_m": tolerance, "controller": controller,
            "grasps": int(len(held)), "settle_median_mm": float(np.median(settle) * 1e3),
            "sim_success_rate": float(held.mean()), "stored_sim_success_rate": float(stored.mean()),
            "changed": int((held != stored).sum()), "seconds": seconds, "seconds_setup": t_setup}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hands", default="fetch,panda,barrett,allegro,human")
    ap.add_argument("--objects", default=None, help="comma-separated (default: every stored object)")
    ap.add_argument("--tolerances", default=None, help="comma-separated metres (default: the module's)")
    ap.add_argument("--controllers", default=None, help="comma-separated finger controllers (default: the settings')")
    ap.add_argument("--out", default="bench/results/physics_pairs.json")
    a = ap.parse_args()
    import numpy as np

    import ngdata.physics as physics

    tolerances = [float(x) for x in a.tolerances.split(",")] if a.tolerances else [physics.HULL_TOLERANCE_M]
    controllers = a.controllers.split(",") if a.controllers else [physics.PhysicsSettings().controller]
    objects = a.objects.split(",") if a.objects else sorted(p.name for p in GRASPS.iterdir() if p.is_dir())
    rows = []
    for obj in objects:
        for hand in a.hands.split(","):
            if not (GRASPS / obj / hand / "grasps.zarr").exists():
                continue
            for tol in tolerances:
                for controller in controllers:
                    r = check_pair(obj, hand, tol, controller)
                    rows.append(r)
                    print(f"{obj:16s} {hand:8s} {controller:9s} tol {tol * 1e3:.1f} mm: held "
                          f"{r['sim_success_rate']:.2f} (stored {r['stored_sim_success_rate']:.2f}, {r['changed']} "
                          f"changed) settle {r['settle_median_mm']:.1f} mm {r['seconds']:.1f} s", flush=True)
    if len(tolerances) > 1:
        base = {(r["object"], r["hand"], r["controller"]): r["seconds"] for r in rows
                if r["hull_tolerance_m"] == tolerances[0]}
        for r in rows:
            r["speedup_vs_first_tolerance"] = base[(r["object"], r["hand"], r["controller"])] / r["seconds"]
    for controller in controllers:
        for hand in a.hands.split(","):
            rates = [r["sim_success_rate"] for r in rows if r["hand"] == hand and r["controller"] == controller]
            if rates:
                print(f"{hand:8s} {controller:9s} held mean {np.mean(rates):.2f} [min {min(rates):.2f}, "
                      f"max {max(rates):.2f}] over {len(rates)} objects")
    Path(a.out).write_text(json.dumps({"tolerances": tolerances, "controllers": controllers, "pairs": rows},
                                      indent=2))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
