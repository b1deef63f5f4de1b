"""The human hand: anny's right hand (CC0 mesh data), articulated as rigid per-bone segments.

anny (NAVER, Apache-2.0 code, CC0 data) gives a skinned hand mesh (``rig='anny-hand.R'``,
``topology='hand.R'``, 21 bones) in its rest pose at the default phenotype. We articulate it as
GraspIt articulates its HumanHand: each bone carries a rigid, watertight segment (the convex hull
of the skin vertices that bone dominates, with neighbouring segments overlapping at the joints;
the palm is the union of the wrist's and the four metacarpals' pieces),
and the skeleton becomes a kinematic tree of 20 revolute joints with human ranges of motion:

- index, middle, ring, little: MCP abduction and flexion, PIP flexion, DIP flexion (4 x 4);
- thumb: CMC opposition (about the hand's long axis) and flexion, MCP flexion, IP flexion.

Finger flexion axes are ``bone direction x palmar normal`` at rest, so positive flexion curls a
finger towards the palm; the thumb flexes about the rig's own thumb-bone x axes (its plane of
flexion is not the palm's), signed so that flexion moves its pad palmar and ulnar. The base frame has its origin at the wrist joint, +x along the hand (wrist to
middle knuckle), +z the palmar normal, +y = z x x (towards the little finger).
The rest pose (anny's, fingers slightly flexed) is q = 0. Skinning is not used at run time: the
extracted rest geometry is cached under ``<cache>/hands/``.
"""

from __future__ import annotations

import logging

import numpy as np
import trimesh

from ngdata.assets import atomic_savez, cache_root, package_version
from ngdata.hands.hand import Finger, HandSpec
from ngdata.hands.kinematics import Geom, Joint, KinematicTree, Link, transform

log = logging.getLogger(__name__)

FINGERS = {2: "index", 3: "middle", 4: "ring", 5: "little"}
PALM_BONES = ("root", "wrist.R", "metacarpal1.R", "metacarpal2.R", "metacarpal3.R", "metacarpal4.R")
#: Ranges of motion (radians), after common clinical tables (flexion positive).
LIMITS = {
    "mcp_abd": (-0.35, 0.35),
    "mcp_flex": (-0.30, 1.57),
    "pip": (0.0, 1.92),
    "dip": (-0.10, 1.40),
    "thumb_cmc_opp": (0.0, 1.20),
    "thumb_cmc_flex": (-0.30, 0.80),
    "thumb_mcp": (-0.20, 1.00),
    "thumb_ip": (-0.30, 1.40),
}
SEGMENT_WEIGHT = 0.3  # a vertex joins a bone's segment when that bone's skinning weight >= this


def _anny_rest() -> dict[str, np.ndarray]:
    """Rest geometry of anny's right hand (cached as .npz; anny is imported only to fill it)."""
    version = package_version("anny")
    path = cache_root() / "hands" / f"anny-{version}-hand.R-v2.npz"
    if path.exists():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    import anny
    import torch

    model = anny.Anny(rig="anny-hand.R", topology="hand.R")
    with torch.no_grad():
        out = model()
    data = {
        "vertices": out["rest_vertices"][0].double().numpy(),
        "faces": model.get_triangular_faces().numpy().astype(np.int64),
        "bone_heads": out["rest_bone_heads"][0].double().numpy(),
        "bone_rotations": out["rest_bone_poses"][0, :, :3, :3].double().numpy(),  # bone y along the bone
        "bone_labels": np.array(model.bone_labels),
        "bone_parents": np.array(model.bone_parents),
        "vertex_bone_indices": model.vertex_bone_indices.numpy().astype(np.int64),
        "vertex_bone_weights": model.vertex_bone_weights.double().numpy(),
    }
    atomic_savez(path, **data)
    return data


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def load_links_joints() -> tuple[dict[str, Link], list[Joint], str]:
    d = _anny_rest()
    labels = [str(x) for x in d["bone_labels"]]
    bone = {n: i for i, n in enumerate(labels)}
    heads = d["bone_heads"]
    V, F = d["vertices"], d["faces"]
    W = np.zeros((len(V), len(labels)))
    np.put_along_axis(W, d["vertex_bone_indices"], d["vertex_bone_weights"], axis=1)
    W[:, bone["wrist.R"]] += W[:, bone["root"]]

    # base frame from the skeleton: x along the hand, z palmar normal (right hand: l x f)
    wrist = heads[bone["wrist.R"]]
    f = _unit(heads[bone["finger3-1.R"]] - wrist)
    lateral = heads[bone["finger2-1.R"]] - heads[bone["finger5-1.R"]]  # little -> index
    n = _unit(np.cross(lateral, f))
    y = _unit(np.cross(n, f))
    R_bw = np.stack([f, y, np.cross(f, y)])  # rows: base axes in anny's frame
    to_base = lambda p: (np.asarray(p) - wrist) @ R_bw.T  # noqa: E731
    Vb, Hb = to_base(V), to_base(heads)
    n_b, x_b, y_b = np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])

    # segments: bone groups -> link names
    groups: dict[str, list[str]] = {"palm": list(PALM_BONES)}
    groups["thumb_metacarpal"] = ["finger1-1.R"]
    groups["thumb_proximal"] = ["finger1-2.R"]
    groups["thumb_distal"] = ["finger1-3.R"]
    for k, name in FINGERS.items():
        for seg, suffix in ((1, "proximal"), (2, "middle"), (3, "distal")):
            groups[f"{name}_{suffix}"] = [f"finger{k}-{seg}.R"]
    dominant = np.argmax(W[F].sum(axis=1), axis=1)  # (F,) bone with most weight on each face
    links: dict[str, Link] = {}
    for link_name, bones in groups.items():
        origin = np.zeros(3) if link_name == "palm" else Hb[bone[bones[0]]]
        geoms = []
        # one convex piece per bone (the palm is a union of wrist and metacarpal pieces)
        for b in bones:
            ids = [bone[b]] + ([bone["root"]] if b == "wrist.R" else [])
            if b == "root":
                continue
            mask = np.zeros(len(V), bool)
            mask[F[np.isin(dominant, ids)].ravel()] = True
            mask |= W[:, ids].sum(axis=1) >= SEGMENT_WEIGHT
            if mask.sum() >= 4:
                geoms.append(Geom(trimesh.Trimesh(Vb[mask] - origin).convex_hull, f"anny hand.R bone {b}"))
        links[link_name] = Link(link_name, geoms)

    joints: list[Joint] = []

    def add(name, parent, child, parent_origin, at, axis, limits):
        if child not in links:
            links[child] = Link(child)
        joints.append(Joint(name, "revolute", parent, child, transform(None, at - parent_origin),
                            _unit(axis), limits[0], limits[1]))

    def direction(b):
        k = bone[b]
        kids = [i for i, p in enumerate(d["bone_parents"]) if p == k]
        return _unit(Hb[kids[0]] - Hb[k]) if kids else None

    # fingers
    for k, name in FINGERS.items():
        h1, h2, h3 = (Hb[bone[f"finger{k}-{s}.R"]] for s in (1, 2, 3))
        d1, d2 = direction(f"finger{k}-1.R"), direction(f"finger{k}-2.R")
        d3 = direction(f"finger{k}-3.R") or d2
        add(f"{name}_mcp_abd", "palm", f"{name}_knuckle", np.zeros(3), h1, n_b, LIMITS["mcp_abd"])
        add(f"{name}_mcp_flex", f"{name}_knuckle", f"{name}_proximal", h1, h1, np.cross(d1, n_b), LIMITS["mcp_flex"])
        add(f"{name}_pip", f"{name}_proximal", f"{name}_middle", h1, h2, np.cross(d2, n_b), LIMITS["pip"])
        add(f"{name}_dip", f"{name}_middle", f"{name}_distal", h2, h3, np.cross(d3, n_b), LIMITS["dip"])
    # thumb: flexion about the rig's own bone x axes (the thumb's plane of flexion is the rig
    # designer's, not the palm's), signed so that flexion moves the pad palmar and ulnar
    t1, t2, t3 = (Hb[bone[f"finger1-{s}.R"]] for s in (1, 2, 3))
    n_t = _unit(n_b + y_b)

    def thumb_axis(b):
        e = direction(b)
        e = direction("finger1-2.R") if e is None else e
        a = R_bw @ d["bone_rotations"][bone[b]][:, 0]
        return a if np.dot(np.cross(a, e), n_t) > 0 else -a

    add("thumb_cmc_opp", "palm", "thumb_base", np.zeros(3), t1, -x_b, LIMITS["thumb_cmc_opp"])
    add("thumb_cmc_flex", "thumb_base", "thumb_metacarpal", t1, t1, thumb_axis("finger1-1.R"), LIMITS["thumb_cmc_flex"])
    add("thumb_mcp", "thumb_metacarpal", "thumb_proximal", t1, t2, thumb_axis("finger1-2.R"), LIMITS["thumb_mcp"])
    add("thumb_ip", "thumb_proximal", "thumb_distal", t2, t3, thumb_axis("finger1-3.R"), LIMITS["thumb_ip"])
    return links, joints, f"anny-{package_version('anny')}"


def make_spec(tree: KinematicTree, meshes: dict[str, trimesh.Trimesh]) -> HandSpec:
    from ngdata.hands.specs import palm_frame, palm_surface_origin

    T0 = tree.link_transforms(np.zeros((1, tree.dof)))[0]
    knuckles = np.array([T0[tree.link_index[f"{n}_proximal"], :3, 3] for n in FINGERS.values()])
    centre = 0.5 * knuckles.mean(axis=0)  # halfway from the wrist to the knuckles
    origin = palm_surface_origin(tree, meshes, ["palm"], [0, 0, 1], centre=centre)
    fingers = [Finger(name, {f"{name}_mcp_flex": 1.0, f"{name}_pip": 1.0, f"{name}_dip": 0.7},
                      (f"{name}_proximal", f"{name}_middle", f"{name}_distal")) for name in FINGERS.values()]
    fingers.append(Finger("thumb", {"thumb_cmc_flex": 0.4, "thumb_mcp": 0.8, "thumb_ip": 1.0},
                          ("thumb_metacarpal", "thumb_proximal", "thumb_distal")))
    return HandSpec(
        name="human",
        title="Human right hand (anny, 20 DoF)",
        root=tree.root,
        fingers=tuple(fingers),
        # open pre-shape: a flat hand (fingers slightly hyper-extended, thumb abducted), so the palm
        # meets the object first and the fingers wrap it, as GraspIt's HumanHand pre-shape does
        q_open={"thumb_cmc_opp": 0.3, "thumb_cmc_flex": -0.3,
                **{f"{n}_mcp_flex": -0.25 for n in FINGERS.values()}},
        T_base_palm=palm_frame([0, 0, 1], [0, 1, 0], origin),
        source={"package": "anny", "version": package_version("anny"),
                "file": "Anny(rig='anny-hand.R', topology='hand.R'), default phenotype, rest pose"},
        license="CC0-1.0 (anny mesh data; anny code Apache-2.0)",
        preshape={"thumb_opposition": "thumb_cmc_opp", **{f"{n}_spread": f"{n}_mcp_abd" for n in FINGERS.values()}},
        preshape_range={"thumb_cmc_opp": (0.0, 0.8), **{f"{n}_mcp_abd": (-0.15, 0.15) for n in FINGERS.values()}},
        articulation=("rigid per-bone segments: convex hulls of the skin vertices each bone dominates "
                      f"(skinning weight >= {SEGMENT_WEIGHT}), posed by forward kinematics; no skinning"),
        notes="Synergy after human coupling: DIP = 0.7 x PIP; thumb CMC, MCP and IP close together.",
    )
