"""The Franka Panda hand from example-robot-data 6.0.0 against the one from pybullet_data.

``ngdata.hands`` used to read ``pybullet_data/franka_panda/panda.urdf`` (OBJ meshes); it now reads
``example-robot-data`` 6.0.0's ``panda_description`` (Collada meshes, franka_description upstream).
This builds both hands the project's way (URDF parsed, each link made watertight by
``link_solid``) and compares, per link (``panda_hand``, ``panda_leftfinger``, ``panda_rightfinger``):

- the description's mesh (after reading and welding) and the processed solid: vertex and face
  counts, the repair method, watertightness, volume, area and bounding box;
- distances between the two solids, posed in the hand frame (q = 0 and q = 0.04 m): symmetric
  Hausdorff (over surface samples and vertices) and Chamfer (mean of the two directed mean
  distances), exact point-to-triangle distances;

and for the whole hand: joint origins, axes, limits and mimics; the palm frame ``T_base_palm``;
the forward kinematics of a few joint vectors; the posed union's volume and bounds.

Needs pybullet (for pybullet_data) and pycollada. Prints figures and writes JSON (``--out``):

    python bench/panda_source.py
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
Q_FK = (0.0, 0.01, 0.02, 0.03, 0.04)


def _old_load():
    """The previous source: pybullet_data's panda.urdf, subtree under panda_hand, visual meshes."""
    from ngdata.assets import package_dir, package_version
    from ngdata.hands.description import parse_urdf

    urdf = package_dir("pybullet_data") / "franka_panda" / "panda.urdf"
    links, joints = parse_urdf(urdf, "panda_hand", geometry="visual")
    return links, joints, f"pybullet-{package_version('pybullet')}"


def _build(load):
    """(tree, raw link meshes, processed link meshes, methods, spec, load seconds) the way
    ``ngdata.hands.specs`` builds a hand (without its cache)."""
    import trimesh

    from ngdata.hands.hand import link_solid
    from ngdata.hands.kinematics import KinematicTree
    from ngdata.hands.specs import _panda_spec

    t0 = time.perf_counter()
    links, joints, key = load()
    seconds = time.perf_counter() - t0
    tree = KinematicTree("panda_hand", links, joints)
    raw, solids, methods = {}, {}, {}
    for name in tree.link_names:
        geoms = [g.mesh for g in links[name].geoms]
        if geoms:
            raw[name] = trimesh.util.concatenate(geoms)
            solids[name], methods[name] = link_solid(geoms, f"panda:{name}")
    spec = _panda_spec(tree, solids)
    return {"tree": tree, "joints": joints, "raw": raw, "solids": solids, "methods": methods, "spec": spec,
            "key": key, "load_s": seconds}


def _mesh_facts(m) -> dict:
    return {"vertices": int(len(m.vertices)), "faces": int(len(m.faces)), "watertight": bool(m.is_watertight),
            "winding_consistent": bool(m.is_winding_consistent), "volume_m3": float(m.volume),
            "area_m2": float(m.area), "bounds_m": np.asarray(m.bounds).round(9).tolist()}


def _directed(a_pts, b_mesh) -> np.ndarray:
    import trimesh

    _, d, _ = trimesh.proximity.closest_point(b_mesh, a_pts)
    return np.asarray(d)


def _distances(a, b, samples: int, seed: int) -> dict:
    """Symmetric Hausdorff and Chamfer between meshes ``a`` and ``b`` (surface samples + vertices)."""
    import trimesh

    pa = np.concatenate([trimesh.sample.sample_surface(a, samples, seed=seed)[0], a.vertices])
    pb = np.concatenate([trimesh.sample.sample_surface(b, samples, seed=seed + 1)[0], b.vertices])
    dab, dba = _directed(pa, b), _directed(pb, a)
    return {"hausdorff_m": float(max(dab.max(), dba.max())), "chamfer_m": float(0.5 * (dab.mean() + dba.mean())),
            "old_to_new_max_m": float(dab.max()), "new_to_old_max_m": float(dba.max()),
            "old_to_new_mean_m": float(dab.mean()), "new_to_old_mean_m": float(dba.mean()),
            "points": [int(len(pa)), int(len(pb))]}


def _posed(h, q: float) -> dict:
    T = h["tree"].link_transforms(np.array([[q]]))[0]
    out = {}
    for name, m in h["solids"].items():
        m = m.copy()
        m.apply_transform(T[h["tree"].link_index[name]])
        out[name] = m
    return out


def _joint(j) -> dict:
    return {"kind": j.kind, "parent": j.parent, "child": j.child, "origin": np.asarray(j.origin).round(9).tolist(),
            "axis": np.asarray(j.axis).round(9).tolist(), "lower": j.lower, "upper": j.upper,
            "mimic": list(j.mimic) if j.mimic else None}


def compare(samples: int) -> dict:
    from ngdata.hands.specs import _panda_load
    from ngdata.watertight import union

    old, new = _build(_old_load), _build(_panda_load)
    res = {"old": {"asset": old["key"], "tree_links": old["tree"].link_names, "load_s": old["load_s"]},
           "new": {"asset": new["key"], "tree_links": new["tree"].link_names, "load_s": new["load_s"]},
           "links": {}, "joints": {}, "fk": {}, "palm": {}, "posed_union": {}}
    for name in LINKS:
        row = {"methods": {"old": old["methods"][name], "new": new["methods"][name]},
               "raw": {"old": _mesh_facts(old["raw"][name]), "new": _mesh_facts(new["raw"][name])},
               "processed": {"old": _mesh_facts(old["solids"][name]), "new": _mesh_facts(new["solids"][name])}}
        row["raw_distance_link_frame"] = _distances(old["raw"][name], new["raw"][name], samples, 0)
        for q in (0.0, 0.04):
            row[f"processed_distance_hand_frame_q{q:g}"] = _distances(
                _posed(old, q)[name], _posed(new, q)[name], samples, 10)
        res["links"][name] = row
    old_j = {j.name: j for j in old["joints"]}
    for j in new["joints"]:
        o = old_j.get(j.name)
        res["joints"][j.name] = {
            "new": _joint(j), "old": _joint(o) if o else None,
            "origin_diff_max": float(np.abs(j.origin - o.origin).max()) if o else None,
            "axis_diff_max": float(np.abs(j.axis - o.axis).max()) if o else None,
            "limits_equal": bool(o and (j.lower, j.upper) == (o.lower, o.upper)),
            "mimic_equal": bool(o and j.mimic == o.mimic)}
    res["joints_only_in_old"] = sorted(set(old_j) - {j.name for j in new["joints"]})
    for q in Q_FK:
        To = old["tree"].link_transforms(np.array([[q]]))[0]
        Tn = new["tree"].link_transforms(np.array([[q]]))[0]
        res["fk"][f"{q:g}"] = {n: float(np.abs(To[old["tree"].link_index[n]] - Tn[new["tree"].link_index[n]]).max())
                               for n in LINKS}
    Po, Pn = np.asarray(old["spec"].T_base_palm), np.asarray(new["spec"].T_base_palm)
    res["palm"] = {"old": Po.round(9).tolist(), "new": Pn.round(9).tolist(),
                   "origin_diff_m": float(np.linalg.norm(Po[:3, 3] - Pn[:3, 3])),
                   "rotation_diff_max": float(np.abs(Po[:3, :3] - Pn[:3, :3]).max())}
    for q in (0.0, 0.04):
        uo, un = union(list(_posed(old, q).values())), union(list(_posed(new, q).values()))
        res["posed_union"][f"{q:g}"] = {"old": _mesh_facts(uo), "new": _mesh_facts(un),
                                        "volume_rel_diff": float(un.volume / uo.volume - 1),
                                        **_distances(uo, un, samples, 20)}
    return res


def report(res: dict) -> None:
    print(f"old {res['old']['asset']} links {res['old']['tree_links']} (read {res['old']['load_s']:.2f} s)")
    print(f"new {res['new']['asset']} links {res['new']['tree_links']} (read {res['new']['load_s']:.2f} s)")
    print(f"{'link':18s} {'stage':9s} {'verts o/n':>12s} {'faces o/n':>12s} {'method o/n':>16s} "
          f"{'watertight':>10s} {'vol cm3 o/n':>15s} {'Hausdorff um':>12s} {'Chamfer um':>10s}")
    for name, row in res["links"].items():
        for stage in ("raw", "processed"):
            o, n = row[stage]["old"], row[stage]["new"]
            dist = row["raw_distance_link_frame"] if stage == "raw" else row["processed_distance_hand_frame_q0"]
            meth = "/".join(",".join(row["methods"][k]) for k in ("old", "new")) if stage == "processed" else "-"
            print(f"{name:18s} {stage:9s} {o['vertices']:>5d}/{n['vertices']:<6d} {o['faces']:>5d}/{n['faces']:<6d} "
                  f"{meth:>16s} {str(o['watertight'])[0]}/{str(n['watertight'])[0]:>8s} "
                  f"{o['volume_m3'] * 1e6:7.3f}/{n['volume_m3'] * 1e6:<7.3f} {dist['hausdorff_m'] * 1e6:12.3f} "
                  f"{dist['chamfer_m'] * 1e6:10.4f}")
        d4 = row["processed_distance_hand_frame_q0.04"]
        bo, bn = np.array(row["processed"]["old"]["bounds_m"]), np.array(row["processed"]["new"]["bounds_m"])
        vo, vn = row["processed"]["old"]["volume_m3"], row["processed"]["new"]["volume_m3"]
        print(f"{'':18s} bounds max |diff| {np.abs(bo - bn).max() * 1e6:.3f} um, volume {(vn / vo - 1) * 1e6:+.2f} ppm; "
              f"at q=0.04 Hausdorff {d4['hausdorff_m'] * 1e6:.3f} um, Chamfer {d4['chamfer_m'] * 1e6:.4f} um")
    for name, j in res["joints"].items():
        print(f"joint {name}: origin diff {j['origin_diff_max']:.2e}, axis diff {j['axis_diff_max']:.2e}, "
              f"limits {j['new']['lower']}..{j['new']['upper']} (equal {j['limits_equal']}), "
              f"mimic {j['new']['mimic']} (equal {j['mimic_equal']})")
    print(f"joints only in the old tree: {res['joints_only_in_old']}")
    print("FK max |T_old - T_new| per q: " + ", ".join(
        f"q={q}: {max(v.values()):.2e}" for q, v in res["fk"].items()))
    p = res["palm"]
    print(f"palm origin old {np.array(p['old'])[:3, 3].round(6).tolist()} new {np.array(p['new'])[:3, 3].round(6).tolist()}"
          f" (|diff| {p['origin_diff_m'] * 1e6:.3f} um, rotation diff {p['rotation_diff_max']:.1e})")
    for q, u in res["posed_union"].items():
        print(f"posed union q={q}: volume {u['old']['volume_m3'] * 1e6:.3f} / {u['new']['volume_m3'] * 1e6:.3f} cm3 "
              f"({u['volume_rel_diff'] * 1e6:+.2f} ppm), watertight {u['old']['watertight']}/{u['new']['watertight']}, "
              f"Hausdorff {u['hausdorff_m'] * 1e6:.3f} um, Chamfer {u['chamfer_m'] * 1e6:.4f} um")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=20000, help="surface samples per mesh for the distances")
    ap.add_argument("--out", default="bench/results/panda_source.json")
    args = ap.parse_args()
    from meta import run_meta

    from ngdata.assets import package_version

    res = compare(args.samples)
    report(res)
    versions = {d: package_version(d) for d in ("pybullet", "pycollada", "trimesh", "manifold3d")}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({**run_meta(), "settings": vars(args), "versions": versions, **res},
                                         indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
