"""How much of the hands each normalisation rule leaves outside the unit sphere, per object.

For each object, sample a few grasps per hand (``ngdata sample``'s pipeline, seeded), pose the hand
models, and count the hand points outside the unit sphere under the object-only rule (vertex mean,
``--radius-factor`` x radius; the default) and the store-dependent scene rule (which has none
outside by construction, at the price of a scale that depends on the grasps). Prints a table;
writes JSON with the run's metadata.

    python bench/normalisation.py --grasps 4 --out bench/results/normalisation.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

PAPER_OBJECTS = ["cracker_box", "soup_can", "mustard_bottle", "pudding_box", "gelatin_box", "potted_meat_can",
                 "bleach_cleanser"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default=",".join(PAPER_OBJECTS))
    ap.add_argument("--hands", default="fetch,panda,barrett,allegro,human")
    ap.add_argument("--grasps", type=int, default=4, help="per (object, hand)")
    ap.add_argument("--max-candidates", type=int, default=1500)
    ap.add_argument("--radius-factor", type=float, default=3.0)
    ap.add_argument("--out", default="bench/results/normalisation.json")
    args = ap.parse_args()
    from meta import run_meta

    from ngdata.contact import object_normalisation, points_outside_unit_sphere, scene_normalisation
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.physics import PhysicsSettings
    from ngdata.sample_app import read_grasps, run_sample
    from ngdata.sampler import SamplerSettings

    rows = []
    for oname in args.objects.split(","):
        obj = load_object(oname)
        per_hand = {}
        with tempfile.TemporaryDirectory() as tmp:
            for h in args.hands.split(","):
                settings = SamplerSettings(max_candidates=args.max_candidates)
                out = Path(tmp) / h
                run_sample(oname, h, args.grasps, 0, out, settings, PhysicsSettings(), sheet=False, show_progress=False)
                g = read_grasps(out / "grasps.zarr")
                per_hand[h] = load_hand(h).pose(g["T_base"], g["q"]).points.reshape(-1, 3)
        o_off, o_scale = object_normalisation(obj.mesh.vertices, args.radius_factor)
        s_off, s_scale = scene_normalisation(obj.mesh.vertices, list(per_hand.values()))
        row = {"object": oname, "object_radius_m": o_scale / args.radius_factor, "scale_object_m": o_scale,
               "scale_scene_m": s_scale, "hands": {}}
        for h, pts in per_hand.items():
            norm = np.linalg.norm((pts - o_off) / o_scale, axis=1)
            row["hands"][h] = {"points": int(len(pts)), "outside_object_rule": points_outside_unit_sphere(pts, o_off, o_scale),
                               "outside_scene_rule": points_outside_unit_sphere(pts, s_off, s_scale),
                               "max_radius_object_rule": float(norm.max())}
        rows.append(row)
        cells = ", ".join(f"{h} {v['outside_object_rule']}/{v['points']}" for h, v in row["hands"].items())
        print(f"{oname:16s} radius {row['object_radius_m']:.3f} m: object rule scale {o_scale:.3f} m "
              f"(outside: {cells}); scene rule scale {s_scale:.3f} m", file=sys.stderr)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({**run_meta(), "grasps_per_hand": args.grasps, "radius_factor": args.radius_factor, "rows": rows},
                  f, indent=2)
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
