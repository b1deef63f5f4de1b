"""The pick test at the true pose, without a model: the ceiling of the Table 2 analog.

``ngmodel pose`` reports, beside the baseline and the with-contact estimates, the pick success at
the object's true pose (its "true pose" column): no pose estimate can do better with the same grasp
rule. That column needs no trained model, only the object, its Fetch grasps and the table scenes,
so this benchmark measures it for every object from the sampler benchmark's stored grasps
(``bench/sampler.py --pairs``: ``<grasps>/<object>/fetch/grasps.zarr``), with the scenes, the grasp
rule (``ngmodel.downstream.choose_grasp``: the held grasp nearest the gripper's home that clears the
table) and the pick settings of ``ngmodel pose``'s defaults.

    python bench/pick_ceiling.py --grasps bench/results/dv15/grasps            # all seven objects
    python bench/pick_ceiling.py --grasps ... --objects cracker_box --poses 40 --part 0/2
    python bench/pick_ceiling.py --grasps ... --pick friction_anchor=true      # a pick.* setting
    python bench/pick_ceiling.py --grasps ... --offsets-mm 10,20,40            # the pose off by that much

With ``--offsets-mm`` each scene is also picked through a pose estimate that is off by exactly that
distance along the table, in a seeded random direction (the grasp chosen, and executed, under the
wrong pose while the object stays at the true one): how far off an estimate may be and still pick.

Prints a table (success, and the failures by reason, per object) and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("NGDATA_THREADS", "1")

OBJECTS = ["cracker_box", "soup_can", "mustard_bottle", "pudding_box", "gelatin_box", "potted_meat_can",
           "bleach_cleanser"]


def ceiling(object_name: str, grasps_root: Path, poses: int, seed: int, pick_overrides: dict,
            offsets_mm: tuple[float, ...] = ()) -> dict:
    """Pick trials at the true pose for one object, and through poses off by ``offsets_mm`` along the
    table: {"trials": [...], "success": rate, "success_offset": {mm: rate}, ...}."""
    import numpy as np

    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.physics import object_mass
    from ngdata.pick import PickSettings, pick_simulator
    from ngdata.sample_app import read_grasps
    from ngmodel.downstream import PoseRunConf, _scene_poses, choose_grasp

    conf = PoseRunConf(poses=poses, seed=seed)
    pick = replace(PickSettings(), **pick_overrides)
    obj, hand = load_object(object_name), load_hand(conf.grasp_hand)
    g = read_grasps(grasps_root / object_name / conf.grasp_hand / "grasps.zarr")
    T_base, q, ok = g["T_base"], g["q"], g["sim_success"].astype(bool)
    home = np.asarray(conf.home_m, float)

    def choose(T_world_object):
        return choose_grasp(hand, T_base, q, ok, T_world_object, home, conf.clearance_m)

    rng = np.random.default_rng(seed)
    scenes = _scene_poses(obj.mesh, conf, rng, graspable=lambda T: choose(T) is not None)
    trials = []
    t0 = time.time()
    with pick_simulator(obj.mesh, object_mass(obj), hand, pick) as sim:
        for k, T_true in enumerate(scenes):
            gi = choose(T_true)
            if gi is None:
                trials.append({"trial": k, "grasp": None, "success": False, "reason": "no reachable grasp"})
                continue
            r = sim.pick(T_true, T_true @ T_base[gi], q[gi])
            row = {"trial": k, "grasp": int(gi), "success": bool(r.success), "reason": r.reason, "lift_m": r.lift_m}
            angle = np.random.default_rng([seed, k, 3]).uniform(0, 2 * np.pi)  # one direction per scene
            for mm in offsets_mm:
                T_est = T_true.copy()
                T_est[:2, 3] += 1e-3 * mm * np.array([np.cos(angle), np.sin(angle)])
                ge = choose(T_est)
                ok_est = ge is not None and sim.pick(T_true, T_est @ T_base[ge], q[ge]).success
                row[f"success_offset_{mm:g}mm"] = bool(ok_est)
            trials.append(row)
    reasons = Counter(t["reason"] for t in trials if not t["success"])
    return {"object": object_name, "poses": poses, "seed": seed, "pick": pick_overrides,
            "success": float(np.mean([t["success"] for t in trials])), "failures": dict(reasons),
            "grasps_used": len({t["grasp"] for t in trials if t["grasp"] is not None}),
            "success_offset": {f"{mm:g}": float(np.mean([t.get(f"success_offset_{mm:g}mm", False) for t in trials]))
                               for mm in offsets_mm},
            "seconds": time.time() - t0, "trials": trials}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", required=True, help="folder of <object>/fetch/grasps.zarr (bench/sampler.py --pairs)")
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pick", action="append", default=[], metavar="KEY=VALUE", help="a pick.* setting (repeatable)")
    ap.add_argument("--offsets-mm", default="", help="comma-separated pose offsets along the table, mm")
    ap.add_argument("--part", default="0/1", help="K/N: every N-th object starting at K")
    ap.add_argument("--out", default="bench/results/pick_ceiling")
    args = ap.parse_args()
    k, n = (int(x) for x in args.part.split("/"))
    objects = [o for i, o in enumerate(args.objects.split(",")) if i % n == k]
    from sampler import setting_overrides  # bench/sampler.py, beside this script

    from ngdata.pick import PickSettings

    overrides = setting_overrides(args.pick, PickSettings, "--pick")
    offsets = tuple(float(x) for x in args.offsets_mm.split(",") if x)
    rows = []
    for name in objects:
        row = ceiling(name, Path(args.grasps), args.poses, args.seed, overrides, offsets)
        rows.append(row)
        print(line(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"pick_ceiling_{k}of{n}.json"
    path.write_text(json.dumps(rows, indent=2))
    extra = "".join(f" {mm:g} mm off |" for mm in offsets)
    print(f"| object | trials | success at the true pose | failures | grasps used | seconds |{extra}")
    print("|---" * (6 + len(offsets)) + "|")
    for row in rows:
        print(line(row))
    print(f"wrote {path}")


def line(row: dict) -> str:
    """One table row: success at the true pose, failures by reason, and success per pose offset."""
    fails = ", ".join(f"{r} {c}" for r, c in sorted(row["failures"].items())) or "-"
    extra = "".join(f" {v:.2f} |" for v in row["success_offset"].values())
    return (f"| {row['object']} | {row['poses']} | {row['success']:.2f} | {fails} | {row['grasps_used']} | "
            f"{row['seconds']:.0f} |{extra}")


if __name__ == "__main__":
    main()
