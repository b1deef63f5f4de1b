"""Readers for robot description files (URDF, MJCF) into :mod:`ngdata.hands.kinematics` trees.

Only what hands need is read: the link/body subtree under a root, joints (revolute/hinge,
prismatic/slide, fixed, mimic), and link geometry (meshes and box/cylinder/sphere primitives)
placed in the link frame, in metres.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import trimesh

from ngdata.errors import NgDataError
from ngdata.hands.kinematics import Geom, Joint, Link, quat_matrix, rpy_matrix, transform


def _floats(text: str | None, default) -> np.ndarray:
    return np.array([float(x) for x in text.split()]) if text else np.array(default, float)


def _load_mesh(path: Path, scale=None) -> trimesh.Trimesh:
    """One mesh from a mesh file (a Collada scene's geometries are placed by its node transforms
    and concatenated), vertices merged."""
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except ImportError as exc:  # trimesh reads Collada (.dae) through pycollada
        raise NgDataError(f"reading {path.name} needs a package that is not installed ({exc}); "
                          "reinstall the project") from exc
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    if scale is not None:
        mesh.apply_scale(scale)
    return mesh


def _primitive(kind: str, dims: np.ndarray) -> trimesh.Trimesh:
    if kind == "box":
        return trimesh.creation.box(extents=dims)
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=32)
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=dims[0])
    if kind == "capsule":
        return trimesh.creation.capsule(radius=dims[0], height=dims[1], count=[16, 16])
    raise ValueError(f"unsupported primitive {kind!r}")


def _resolve_package_path(filename: str, base: Path) -> Path:
    """Resolve ``package://pkg/rest`` or a relative path against the description's folder."""
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        parts = Path(rest).parts
        for k in range(len(parts)):
            tail = Path(*parts[k:])
            for root in [base, *base.parents]:
                if (root / tail).exists():
                    return root / tail
        raise FileNotFoundError(f"cannot resolve {filename!r} from {base}")
    return (base / filename).resolve()


def parse_urdf(path: str | Path, root: str, geometry: str = "visual") -> tuple[dict[str, Link], list[Joint]]:
    """Links (with geometry) and joints of the subtree of URDF ``path`` under link ``root``."""
    path = Path(path)
    tree = ET.parse(path).getroot()
    joints_all = []
    for j in tree.findall("joint"):
        origin = j.find("origin")
        T = transform(
            rpy_matrix(_floats(origin.get("rpy") if origin is not None else None, [0, 0, 0])),
            _floats(origin.get("xyz") if origin is not None else None, [0, 0, 0]),
        )
        axis_el = j.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else None, [1, 0, 0])
        limit = j.find("limit")
        mimic_el = j.find("mimic")
        mimic = None
        if mimic_el is not None:
            mimic = (mimic_el.get("joint"), float(mimic_el.get("multiplier", 1)), float(mimic_el.get("offset", 0)))
        kind = {"continuous": "revolute"}.get(j.get("type"), j.get("type"))
        joints_all.append(
            Joint(
                name=j.get("name"),
                kind=kind,
                parent=j.find("parent").get("link"),
                child=j.find("child").get("link"),
                origin=T,
                axis=axis / (np.linalg.norm(axis) or 1.0),
                lower=float(limit.get("lower", 0)) if limit is not None else 0.0,
                upper=float(limit.get("upper", 0)) if limit is not None else 0.0,
                mimic=mimic,
            )
        )
    # keep only the subtree under root
    keep, frontier = {root}, [root]
    while frontier:
        name = frontier.pop()
        for j in joints_all:
            if j.parent == name and j.child not in keep:
                keep.add(j.child)
                frontier.append(j.child)
    joints = [j for j in joints_all if j.parent in keep and j.child in keep]
    links: dict[str, Link] = {}
    for el in tree.findall("link"):
        name = el.get("name")
        if name not in keep:
            continue
        link = Link(name)
        for g in el.findall(geometry):
            origin = g.find("origin")
            T = transform(
                rpy_matrix(_floats(origin.get("rpy") if origin is not None else None, [0, 0, 0])),
                _floats(origin.get("xyz") if origin is not None else None, [0, 0, 0]),
            )
            shape = g.find("geometry")[0]
            if shape.tag == "mesh":
                file = _resolve_package_path(shape.get("filename"), path.parent)
                scale = _floats(shape.get("scale"), [1, 1, 1])
                mesh = _load_mesh(file, None if np.allclose(scale, 1) else scale)
                source = file.name
            elif shape.tag == "box":
                mesh, source = _primitive("box", _floats(shape.get("size"), [0, 0, 0])), "box"
            elif shape.tag == "cylinder":
                mesh = _primitive("cylinder", np.array([float(shape.get("radius")), float(shape.get("length"))]))
                source = "cylinder"
            elif shape.tag == "sphere":
                mesh, source = _primitive("sphere", np.array([float(shape.get("radius"))])), "sphere"
            else:
                continue
            mesh.apply_transform(T)
            link.geoms.append(Geom(mesh, source))
        links[name] = link
    return links, joints


def parse_mjcf(path: str | Path, root_body: str, mesh_dir: str | Path,
               includes: tuple[str, ...] = ()) -> tuple[dict[str, Link], list[Joint]]:
    """Links and joints of the body subtree of MJCF ``path`` under body ``root_body``.

    Angles are read in radians (``euler``) or as (w, x, y, z) quaternions; a body's first joint
    (hinge or slide, at the body origin) connects it to its parent body; box sizes are half
    extents. Mesh assets are looked up by name in the file's ``<asset>`` block and read from
    ``mesh_dir``; ``includes`` names sibling files that hold the assets and defaults when the
    file itself does not include them. Joint defaults of a body's ``childclass`` are applied (``type``).
    """
    path, mesh_dir = Path(path), Path(mesh_dir)
    docs = [ET.parse(path).getroot()]
    names = [inc.get("file") for inc in docs[0].iter("include")] + list(includes)
    docs += [ET.parse(path.parent / n).getroot() for n in names]
    assets = {m.get("name"): m.get("file") for d in docs for m in d.iter("mesh") if m.get("file")}
    class_joint_type = {}
    for d in docs:
        for dflt in d.iter("default"):
            cls = dflt.get("class")
            j = dflt.find("joint")
            if cls and j is not None and j.get("type"):
                class_joint_type[cls] = j.get("type")
    body = next((b for d in docs for b in d.iter("body") if b.get("name") == root_body), None)
    if body is None:
        raise ValueError(f"MJCF {path}: no body named {root_body!r}")

    def frame(el) -> np.ndarray:
        R = np.eye(3)
        if el.get("quat"):
            R = quat_matrix(_floats(el.get("quat"), [1, 0, 0, 0]))
        elif el.get("euler"):
            e = _floats(el.get("euler"), [0, 0, 0])
            R = rpy_matrix(e)  # MuJoCo's default eulerseq "xyz" is extrinsic x, y, z as URDF rpy
        return transform(R, _floats(el.get("pos"), [0, 0, 0]))

    links: dict[str, Link] = {}
    joints: list[Joint] = []

    def visit(b, parent: str | None, childclass: str | None):
        name = b.get("name")
        childclass = b.get("childclass", childclass)
        link = Link(name)
        for g in b.findall("geom"):
            kind = g.get("type", "mesh" if g.get("mesh") else "sphere")
            if kind == "mesh":
                mesh = _load_mesh(mesh_dir / assets[g.get("mesh")])
                source = assets[g.get("mesh")]
            elif kind == "box":
                mesh, source = _primitive("box", 2 * _floats(g.get("size"), [0, 0, 0])), "box"
            elif kind == "cylinder":
                r, h = _floats(g.get("size"), [0, 0])[:2]
                mesh, source = _primitive("cylinder", np.array([r, 2 * h])), "cylinder"
            elif kind == "sphere":
                mesh, source = _primitive("sphere", _floats(g.get("size"), [0])[:1]), "sphere"
            else:
                continue
            mesh.apply_transform(frame(g))
            link.geoms.append(Geom(mesh, source))
        links[name] = link
        if parent is not None:
            j = b.find("joint")
            if j is None:
                joints.append(Joint(f"{name}_fixed", "fixed", parent, name, frame(b)))
            else:
                jtype = j.get("type", class_joint_type.get(childclass, "hinge"))
                rng = _floats(j.get("range"), [0, 0])
                axis = _floats(j.get("axis"), [0, 0, 1])
                joints.append(
                    Joint(
                        j.get("name"),
                        {"hinge": "revolute", "slide": "prismatic"}[jtype],
                        parent,
                        name,
                        frame(b),
                        axis / np.linalg.norm(axis),
                        float(rng[0]),
                        float(rng[1]),
                    )
                )
        for child in b.findall("body"):
            visit(child, name, childclass)

    visit(body, None, None)
    return links, joints
