"""The exact-SDF reference of the paper's Chamfer protocol, and what moves it.

The protocol scores the uniform queries predicted inside the object against the object's rendered
surface cloud, so even the exact SDF scores the mean squared depth of the object's interior (which
scales as 1 / scale^2) plus a surface-to-prediction term that falls with the query density. This
scores, on one scene's fused object cloud:

- the exact SDF at the store's normalisation and at the object-only rule (vertex mean, 3 x radius),
- with 100,000 (the paper's appendix) and 1,000,000 (the authors' script) queries,
- with the script's threshold (SDF < 1e-4) and the strict one (SDF < 0),
- and a field that is negative only in a thin shell under the surface (``--shell`` deep, in
  normalised units): it scores below the exact SDF, so the exact SDF is a reference, not a floor.

    python bench/chamfer_reference.py --dataset outputs/demo/dataset/dataset.zarr --object cracker_box
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--object", default="cracker_box")
    ap.add_argument("--hand", default="fetch", help="whose scene 0 gives the fused object cloud")
    ap.add_argument("--shell", type=float, default=0.01, help="thin-shell depth, normalised units")
    ap.add_argument("--out", default="bench/results/chamfer_reference.json")
    args = ap.parse_args()
    from meta import run_meta

    from ngdata.contact import object_normalisation, points_outside_unit_sphere, scene_normalisation
    from ngdata.hands import load_hand
    from ngdata.store import open_dataset
    from ngmodel.evaluate import uniform_ball
    from ngmodel.metrics import chamfer_paper

    o = open_dataset(args.dataset).object(args.object)
    obj = o.load_object()
    pts, _, lab = o.hand(args.hand).cloud(0)
    cloud_m = o.to_metres(pts[lab == 0])
    hand_points = []  # every scene's posed hand points (metres), for the scene rule and the outside counts
    for h in o.hands:
        hd = o.hand(h)
        hand_points.append(load_hand(h).pose(hd.array("T_base"), hd.array("q")).points.reshape(-1, 3))
    all_hand = np.concatenate(hand_points)
    rules = {"store (" + o.normalisation.get("rule", "scene") + ")": (o.offset_m, o.scale_m),
             "object (authors)": object_normalisation(obj.mesh.vertices, 3.0),
             "scene (these hands)": scene_normalisation(obj.mesh.vertices, hand_points)}
    scales = []
    for label, (offset, scale) in rules.items():
        n_out = points_outside_unit_sphere(all_hand, offset, scale)
        scales.append({"normalisation": label, "scale_m": float(scale), "hand_points": int(len(all_hand)),
                       "hand_points_outside": n_out})
        print(f"{label:20s} scale {scale:.4f} m; hand points outside the unit sphere: {n_out} of {len(all_hand)}",
              file=sys.stderr)
    rows = []
    for queries in (100_000, 1_000_000):  # (the store's own rule repeats one of the others: a check)
        q = uniform_ball(queries, 0)
        for label, (offset, scale) in rules.items():
            t0 = time.perf_counter()
            sd = obj.signed_distance(q * scale + offset) / scale
            t_sdf = time.perf_counter() - t0
            gt = (cloud_m - offset) / scale
            for field, inside_of in (("exact SDF", lambda thr, sd=sd: sd < thr),
                                     (f"shell {args.shell:g}", lambda thr, sd=sd: (sd < thr) & (sd > -args.shell))):
                for thr in (1e-4, 0.0):
                    cd = 1e3 * chamfer_paper(q[inside_of(thr)], gt)
                    rows.append({"queries": queries, "normalisation": label, "scale_m": float(scale), "field": field,
                                 "threshold": thr, "cd_object_x1e3": cd, "sdf_seconds": t_sdf})
                    print(f"{queries:>9,} queries  {label:18s} scale {scale:.3f} m  {field:12s} SDF < {thr:<6g} "
                          f"CD object {cd:6.2f} x1e-3", file=sys.stderr)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({**run_meta(), "dataset": args.dataset, "object": args.object, "scales": scales, "rows": rows}, f, indent=2)
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
