"""The paper protocol's floor: the exact object SDF scored as a reconstruction.

The protocol measures the uniform queries *inside* the object against the object's *surface*
cloud, so a perfect reconstruction still scores the mean squared depth of the object's interior,
which depends on the normalisation. This prints that floor for the store's normalisation and for
the authors' (offset = mean vertex, scale = 3 x max radius), on one scene's ground-truth cloud.

    python bench/chamfer_floor.py --dataset outputs/datasets/paper/dataset.zarr --object cracker_box
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--object", default="cracker_box")
    ap.add_argument("--hand", default="fetch", help="whose scene 0 gives the ground-truth object cloud")
    ap.add_argument("--queries", type=int, default=100000)
    ap.add_argument("--out", default="bench/results/chamfer_floor.json")
    args = ap.parse_args()
    from ngdata.store import open_dataset
    from ngmodel.evaluate import uniform_ball
    from ngmodel.metrics import chamfer_paper

    o = open_dataset(args.dataset).object(args.object)
    obj = o.load_object()
    pts, _, lab = o.hand(args.hand).cloud(0)
    cloud_m = o.to_metres(pts[lab == 0])
    q = uniform_ball(args.queries, 0)
    v = np.asarray(obj.mesh.vertices)
    rows = []
    for label, offset, scale in (("store", o.offset_m, o.scale_m),
                                 ("authors", v.mean(0), 3 * np.linalg.norm(v - v.mean(0), axis=1).max())):
        sd = obj.signed_distance(q * scale + offset) / scale
        cd = 1e3 * chamfer_paper(q[sd < 0], (cloud_m - offset) / scale)  # the exact SDF's inside queries
        rows.append({"normalisation": label, "scale_m": float(scale), "cd_object_floor_x1e3": cd})
        print(f"{label:8s} normalisation: scale {scale:.3f} m, exact-SDF CD object {cd:.2f} x1e-3")
    with open(args.out, "w") as f:
        json.dump({"dataset": args.dataset, "object": args.object, "rows": rows}, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
