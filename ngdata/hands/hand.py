"""One interface for all five hands.

Frames
------
- *base frame*: the hand's root link frame (``HandSpec.root``). ``T_base`` arguments give this
  frame's pose in the object frame (metres).
- *palm frame*: fixed in the base frame (``Hand.T_base_palm``). Origin on the palm surface where an
  object would touch it, +z the approach axis (out of the palm, towards the object), +y the
  closing axis of a parallel gripper (for the multi-fingered hands: across the palm, see
  ``docs/hands.md``), +x completing a right-handed frame.

Joint vectors ``q`` hold the independent joints (``Hand.joint_names``), in radians or metres.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import trimesh

from ngdata.errors import NgDataError
from ngdata.hands.kinematics import KinematicTree
from ngdata.watertight import make_watertight, union

log = logging.getLogger(__name__)

JOINT_TOL = 1e-6
#: How far a base pose's rotation may be from a rotation: ``max |R^T R - I|`` and ``|det R - 1|``,
#: and its last row from ``[0, 0, 0, 1]``. Float32 poses (stored grasps, Warp) are within ~1e-6.
RIGID_TOL = 1e-5


@dataclass(frozen=True)
class Finger:
    """A finger's closing synergy: joint -> rate (signed; q_j += rate * t while closing)."""

    name: str
    synergy: dict[str, float]
    links: tuple[str, ...]


@dataclass(frozen=True)
class HandSpec:
    """What makes a kinematic tree a hand: fingers, pre-shape, palm frame, provenance."""

    name: str
    title: str
    root: str
    fingers: tuple[Finger, ...]
    q_open: dict[str, float]
    T_base_palm: np.ndarray
    source: dict[str, str]
    license: str
    preshape: dict[str, str] = field(default_factory=dict)  # pre-shape dimension -> joint
    #: joint -> (low, high) range the grasp sampler draws that pre-shape joint from
    preshape_range: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: two fingers driven by one joint (mimic): the sampler closes them independently, then
    #: re-centres the hand between the contacts, as a symmetric gripper does on a real object
    parallel_jaw: bool = False
    articulation: str = "rigid links from the robot description"
    notes: str = ""


@dataclass
class PosedHand:
    """Surface samples of a batch of posed hands, in the object frame (metres).

    points, normals : (B, N, 3)
    link_ids : (N,) index into ``link_names`` for each sample
    """

    points: np.ndarray
    normals: np.ndarray
    link_ids: np.ndarray
    link_names: list[str]


class Hand:
    """A hand: kinematic tree + watertight link meshes + surface samples + synergies.

    Parameters
    ----------
    spec : the hand's :class:`HandSpec`
    tree : its :class:`KinematicTree` (rooted at ``spec.root``)
    link_meshes : watertight mesh of each link with geometry, in its link frame
    surface_points : number of surface samples over the whole hand (area-weighted, >= 16 per link)
    seed : seed of the surface samples
    hull_vertices : also include each link's convex-hull vertices (its extreme points, <= 400 per
        link), so clearance checks see the tips and corners that random samples may miss
    """

    def __init__(self, spec: HandSpec, tree: KinematicTree, link_meshes: dict[str, trimesh.Trimesh],
                 surface_points: int = 2048, seed: int = 0, hull_vertices: bool = False):
        self.spec = spec
        self.tree = tree
        self.name = spec.name
        self.link_meshes = link_meshes
        self.mesh_links = [n for n in tree.link_names if n in link_meshes]
        self.T_base_palm = np.asarray(spec.T_base_palm, float)
        self.joint_names = list(tree.dof_names)
        self.lower, self.upper = tree.lower.copy(), tree.upper.copy()
        index = {n: i for i, n in enumerate(self.joint_names)}
        for f in spec.fingers:
            for j in f.synergy:
                if j not in index:
                    raise ValueError(f"hand {spec.name}: finger {f.name} uses unknown joint {j!r}")
        self.q_open = np.clip(np.array([spec.q_open.get(n, 0.0) for n in self.joint_names]), self.lower, self.upper)
        self._sample_surface(surface_points, seed, hull_vertices)

    # -- facts ---------------------------------------------------------------------------------
    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def approach_axis_base(self) -> np.ndarray:
        """(3,) approach direction (palm +z) in the base frame."""
        return self.T_base_palm[:3, 2].copy()

    @property
    def finger_links(self) -> list[str]:
        return [n for n in self.mesh_links if any(n in f.links for f in self.spec.fingers)]

    @property
    def palm_links(self) -> list[str]:
        """Links with geometry that belong to no finger (palm, base)."""
        return [n for n in self.mesh_links if n not in self.finger_links]

    @property
    def contact_links(self) -> list[str]:
        """Links that may touch the object: every link with geometry (fingers and palm)."""
        return list(self.mesh_links)

    def synergy_vector(self, finger: str | None = None) -> np.ndarray:
        """(dof,) closing rates of one finger (or of all fingers together)."""
        v = np.zeros(self.dof)
        index = {n: i for i, n in enumerate(self.joint_names)}
        for f in self.spec.fingers:
            if finger is None or f.name == finger:
                for j, r in f.synergy.items():
                    v[index[j]] = r
        if finger is not None and not np.any(v):
            raise NgDataError(f"hand {self.name}: unknown finger {finger!r}; fingers: "
                              + ", ".join(f.name for f in self.spec.fingers))
        return v

    def close_along_synergy(self, t: float | np.ndarray, q_start: np.ndarray | None = None) -> np.ndarray:
        """Joint vectors after closing every finger by synergy parameter ``t`` (B,) from ``q_start``.

        Each joint moves at its synergy rate and stops at its limit (no contacts considered).
        """
        q0 = self.q_open if q_start is None else np.asarray(q_start, float)
        t = np.atleast_1d(np.asarray(t, float))[:, None]
        return np.clip(q0[None] + t * self.synergy_vector()[None], self.lower, self.upper)

    def preset(self, name: str) -> np.ndarray:
        """Named joint vectors: ``open`` (pre-shape), ``closed`` (synergy to the limits), ``mid``."""
        if name == "open":
            return self.q_open.copy()
        v = self.synergy_vector()
        with np.errstate(divide="ignore", invalid="ignore"):
            span = np.where(v > 0, (self.upper - self.q_open) / v, np.where(v < 0, (self.lower - self.q_open) / v, 0))
        t_full = float(np.max(span))
        if name == "closed":
            return self.close_along_synergy(t_full)[0]
        if name == "mid":
            return 0.5 * (self.q_open + self.close_along_synergy(t_full)[0])
        raise NgDataError(f"joint preset {name!r} is not one of open, mid, closed")

    def facts(self, q: np.ndarray | None = None) -> dict:
        q = self.q_open if q is None else self.check_q(q)[0]
        mesh = self.mesh(np.eye(4), q)
        return {
            "name": self.name,
            "title": self.spec.title,
            "dof": self.dof,
            "joints": self.joint_names,
            "limits": {n: [float(lo), float(hi)] for n, lo, hi in zip(self.joint_names, self.lower, self.upper, strict=False)},
            "q": {n: float(v) for n, v in zip(self.joint_names, q, strict=False)},
            "links": self.mesh_links,
            "fingers": {f.name: f.synergy for f in self.spec.fingers},
            "preshape": self.spec.preshape,
            "approach_axis_base": [float(x) for x in self.approach_axis_base],
            "extents_m": [round(float(x), 5) for x in mesh.extents],
            "watertight": bool(mesh.is_watertight),
            "volume_m3": float(mesh.volume),
            "source": self.spec.source,
            "license": self.spec.license,
            "articulation": self.spec.articulation,
            "provenance": getattr(self, "provenance", None),
        }

    # -- validation ----------------------------------------------------------------------------
    def check_q(self, q) -> np.ndarray:
        """``q`` as (B, dof); a clear error for a wrong length or a value outside a limit."""
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise NgDataError(f"hand {self.name}: q (joint vector) is not an array of numbers ({exc})") from exc
        arr2 = np.atleast_2d(arr)
        if arr.ndim > 2 or arr2.shape[-1] != self.dof:
            raise NgDataError(
                f"hand {self.name}: joint vector has {arr2.shape[-1]} values, expected {self.dof} "
                f"({', '.join(self.joint_names)})"
            )
        if not np.isfinite(arr2).all():
            raise NgDataError(f"hand {self.name}: joint vector has non-finite values")
        bad = (arr2 < self.lower - JOINT_TOL) | (arr2 > self.upper + JOINT_TOL)
        if bad.any():
            b, j = np.argwhere(bad)[0]
            raise NgDataError(
                f"hand {self.name}: joint {self.joint_names[j]!r} = {arr2[b, j]:.4g} is outside its "
                f"limits [{self.lower[j]:.4g}, {self.upper[j]:.4g}]"
            )
        return arr2

    def check_T(self, T_base, name: str = "T_base") -> np.ndarray:
        """``T_base`` as float (4, 4) or (B, 4, 4); a clear error unless every pose is finite and rigid.

        Rigid: the rotation block R is orthonormal (``max |R^T R - I| <= RIGID_TOL``) with
        ``det R = +1`` (within ``RIGID_TOL``: no reflection) and the last row is ``[0, 0, 0, 1]``.
        Vectorised (a few microseconds per pose).
        """
        try:
            T = np.asarray(T_base, dtype=float)
        except (TypeError, ValueError) as exc:
            raise NgDataError(f"hand {self.name}: {name} is not an array of numbers ({exc})") from exc
        if T.ndim not in (2, 3) or T.shape[-2:] != (4, 4):
            raise NgDataError(f"hand {self.name}: {name} has shape {T.shape}, expected (4, 4) or (B, 4, 4) "
                              "homogeneous transforms")
        if not np.isfinite(T).all():
            bad = np.flatnonzero(~np.isfinite(T.reshape(-1, 16)).all(axis=1))
            raise NgDataError(f"hand {self.name}: {name} has non-finite values (NaN or inf) in {len(bad)} "
                              f"pose(s), the first at index {int(bad[0])}")
        T3 = T.reshape(-1, 4, 4)
        R = T3[:, :3, :3]
        orth = np.abs(np.einsum("bji,bjk->bik", R, R) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        row = np.abs(T3[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
        bad = (orth > RIGID_TOL) | (np.abs(det - 1.0) > RIGID_TOL) | (row > RIGID_TOL)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            if row[i] > RIGID_TOL:
                why = f"last row {np.round(T3[i, 3], 6).tolist()} is not [0, 0, 0, 1]"
            elif orth[i] > RIGID_TOL:
                why = (f"its rotation is not orthonormal (max |R^T R - I| = {orth[i]:.3g}, det {det[i]:.4g}: scaled "
                       "or sheared)")
            else:
                why = f"its rotation has det {det[i]:.4g}, not +1 (a reflection)"
            raise NgDataError(f"hand {self.name}: {name} is not a rigid transform at index {i} of {len(T3)}: {why} "
                              f"(tolerance {RIGID_TOL:g})")
        return T

    # -- posing --------------------------------------------------------------------------------
    def _sample_surface(self, n: int, seed: int, hull_vertices: bool = False) -> None:
        areas = np.array([self.link_meshes[n_].area for n_ in self.mesh_links])
        counts = np.maximum(16, np.round(n * areas / areas.sum()).astype(int))
        pts, nrm, ids = [], [], []
        for k, (name, c) in enumerate(zip(self.mesh_links, counts, strict=False)):
            mesh = self.link_meshes[name]
            p, f = trimesh.sample.sample_surface(mesh, int(c), seed=seed + k)
            normals = mesh.face_normals[f]
            if hull_vertices:
                hull = mesh.convex_hull
                keep = np.arange(len(hull.vertices))
                if len(keep) > 400:
                    keep = np.random.default_rng(seed + k).choice(keep, 400, replace=False)
                p = np.concatenate([p, hull.vertices[keep]])
                normals = np.concatenate([normals, hull.vertex_normals[keep]])
            pts.append(p)
            nrm.append(normals)
            ids.append(np.full(len(p), self.tree.link_index[name]))
        self.surface_points_link = np.concatenate(pts)  # (N, 3) in each sample's link frame
        self.surface_normals_link = np.concatenate(nrm)
        self.surface_link_ids = np.concatenate(ids)  # (N,) tree link index
        bounds = np.cumsum([0] + [len(i) for i in ids])
        self._link_slices = [(int(i[0]), slice(int(a), int(b))) for i, a, b in zip(ids, bounds[:-1], bounds[1:], strict=True)]

    def link_poses(self, T_base: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(B, L, 4, 4) link frames in the object frame for base poses (B, 4, 4) and q (B, dof)."""
        T_base = self.check_T(T_base)
        q_shape = np.shape(q)
        q = self.check_q(q)
        n_T, n_q = (1 if T_base.ndim == 2 else len(T_base)), len(q)
        if n_T != n_q and 1 not in (n_T, n_q):  # one of either is paired with every one of the other
            raise NgDataError(f"hand {self.name}: T_base of shape {T_base.shape} holds {n_T} base poses but q of "
                              f"shape {q_shape} holds {n_q} joint vectors (give as many of each, or one of either)")
        B = 0 if 0 in (n_T, n_q) else max(n_T, n_q)
        T_base = np.broadcast_to(T_base.reshape(-1, 4, 4), (B, 4, 4))
        q = np.broadcast_to(q, (B, self.dof))
        return T_base[:, None] @ self.tree.link_transforms(q)

    def pose(self, T_base: np.ndarray, q: np.ndarray) -> PosedHand:
        """Surface points and normals of B posed hands in the object frame (vectorised).

        Parameters
        ----------
        T_base : (B, 4, 4) or (4, 4) base-frame poses in the object frame, metres
        q : (B, dof) or (dof,) joint vectors
        """
        T = self.link_poses(T_base, q)  # (B, L, 4, 4)
        B, N = len(T), len(self.surface_link_ids)
        points, normals = np.empty((B, N, 3)), np.empty((B, N, 3))
        for link, sl in self._link_slices:  # samples are stored contiguously per link
            Rt = T[:, link, :3, :3].transpose(0, 2, 1)  # (B, 3, 3)
            points[:, sl] = self.surface_points_link[sl] @ Rt + T[:, link, None, :3, 3]
            normals[:, sl] = self.surface_normals_link[sl] @ Rt
        return PosedHand(points, normals, self.surface_link_ids, self.tree.link_names)

    def link_meshes_posed(self, T_base: np.ndarray, q: np.ndarray) -> dict[str, trimesh.Trimesh]:
        """Each link's watertight mesh posed in the object frame, for one pose."""
        T_base = self.check_T(T_base)
        if T_base.ndim == 3 and len(T_base) != 1:
            raise NgDataError(f"hand {self.name}: one pose wanted, T_base holds {len(T_base)}")
        q = self.check_q(q)
        if len(q) != 1:
            raise NgDataError(f"hand {self.name}: one pose wanted, q holds {len(q)} joint vectors")
        T = self.link_poses(T_base.reshape(4, 4), q)[0]
        out = {}
        for name in self.mesh_links:
            m = self.link_meshes[name].copy()
            m.apply_transform(T[self.tree.link_index[name]])
            out[name] = m
        return out

    def mesh(self, T_base: np.ndarray, q: np.ndarray) -> trimesh.Trimesh:
        """The posed hand as one watertight mesh (boolean union of its links), object frame."""
        return union(list(self.link_meshes_posed(T_base, q).values()))


def link_solid(geoms: list[trimesh.Trimesh], label: str) -> tuple[trimesh.Trimesh, list[str]]:
    """One watertight solid for a link from its geometry pieces (each repaired or hulled)."""
    solids, methods = [], []
    for g in geoms:
        rep = make_watertight(g, allow_remesh=False, allow_hull=True)
        solids.append(rep.mesh)
        methods.append(rep.method)
    if not solids:
        raise ValueError(f"link {label} has no geometry")
    return (solids[0] if len(solids) == 1 else union(solids)), methods
