"""Kinematic trees and batched forward kinematics (pure NumPy).

A tree is a root link and joints in topological order. Each joint maps its parent link frame to its
child link frame: ``T_parent_child(q) = origin @ motion(axis, q)``, where ``motion`` is a rotation
about ``axis`` (revolute, radians) or a translation along it (prismatic, metres). Mimic joints take
``q = multiplier * q_master + offset``. The independent (actuated) joints, in tree order, are the
degrees of freedom; their vector ``q`` is what every API takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

JOINT_KINDS = ("revolute", "prismatic", "fixed")


@dataclass(frozen=True)
class Joint:
    """One joint of a kinematic tree.

    origin : (4, 4) parent link frame -> joint frame at q = 0
    axis : (3,) unit vector in the joint frame
    lower, upper : limits (rad or m)
    mimic : (master joint name, multiplier, offset) or None
    """

    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    lower: float = 0.0
    upper: float = 0.0
    mimic: tuple[str, float, float] | None = None

    def __post_init__(self):
        if self.kind not in JOINT_KINDS:
            raise ValueError(f"joint {self.name!r}: kind {self.kind!r} not in {JOINT_KINDS}")


@dataclass
class Geom:
    """A piece of link geometry: a mesh in the link frame (metres)."""

    mesh: trimesh.Trimesh
    source: str  # file it came from, or the primitive's name


@dataclass
class Link:
    name: str
    geoms: list[Geom] = field(default_factory=list)


def rpy_matrix(rpy) -> np.ndarray:
    """(3, 3) rotation from URDF roll-pitch-yaw (fixed axes x, y, z)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quat_matrix(wxyz) -> np.ndarray:
    """(3, 3) rotation from a (w, x, y, z) quaternion (normalised here)."""
    w, x, y, z = np.asarray(wxyz, float) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform(rotation=None, translation=None) -> np.ndarray:
    """(4, 4) homogeneous transform."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    if translation is not None:
        T[:3, 3] = translation
    return T


def axis_angle_matrices(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations about a fixed unit ``axis`` (3,) by ``angle`` (B,) radians (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


class KinematicTree:
    """A root link and its joints, with batched forward kinematics.

    Parameters
    ----------
    root : name of the root link (the hand's base frame)
    links : every link of the tree, by name
    joints : every joint whose parent and child are in the tree (any order)
    """

    def __init__(self, root: str, links: dict[str, Link], joints: list[Joint]):
        self.root = root
        self.links = links
        by_parent: dict[str, list[Joint]] = {}
        for j in joints:
            by_parent.setdefault(j.parent, []).append(j)
        order: list[Joint] = []
        stack = list(reversed(by_parent.get(root, [])))
        while stack:  # depth-first (one finger after another), children in declaration order
            j = stack.pop()
            order.append(j)
            stack.extend(reversed(by_parent.get(j.child, [])))
        self.joints = order
        self.link_names = [root] + [j.child for j in order]
        missing = [n for n in self.link_names if n not in links]
        if missing:
            raise ValueError(f"kinematic tree: joints refer to unknown links {missing}")
        self.link_index = {n: i for i, n in enumerate(self.link_names)}
        self.joint_index = {j.name: i for i, j in enumerate(order)}
        moving = [j for j in order if j.kind != "fixed"]
        self.dof_joints = [j for j in moving if j.mimic is None]
        self.dof_names = [j.name for j in self.dof_joints]
        dof_index = {n: i for i, n in enumerate(self.dof_names)}
        for j in moving:
            if j.mimic is not None and j.mimic[0] not in dof_index:
                raise ValueError(f"joint {j.name!r} mimics {j.mimic[0]!r}, which is not a free joint")
        self._dof_index = dof_index
        self.lower = np.array([j.lower for j in self.dof_joints], float)
        self.upper = np.array([j.upper for j in self.dof_joints], float)

    @property
    def dof(self) -> int:
        return len(self.dof_names)

    def joint_values(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Values (B,) of every moving joint, mimic joints included, from ``q`` (B, dof)."""
        out = {}
        for j in self.joints:
            if j.kind == "fixed":
                continue
            if j.mimic is None:
                out[j.name] = q[:, self._dof_index[j.name]]
            else:
                master, mult, off = j.mimic
                out[j.name] = mult * q[:, self._dof_index[master]] + off
        return out

    def link_transforms(self, q: np.ndarray) -> np.ndarray:
        """Link frames in the root frame, (B, L, 4, 4), for joint vectors ``q`` (B, dof).

        Link order is :attr:`link_names` (root first).
        """
        q = np.atleast_2d(np.asarray(q, float))
        B = q.shape[0]
        values = self.joint_values(q)
        T = np.empty((B, len(self.link_names), 4, 4))
        T[:, 0] = np.eye(4)
        for j in self.joints:
            local = np.broadcast_to(j.origin, (B, 4, 4)).copy()
            if j.kind == "revolute":
                local[:, :3, :3] = j.origin[:3, :3] @ axis_angle_matrices(j.axis, values[j.name])
            elif j.kind == "prismatic":
                local[:, :3, 3] += (j.origin[:3, :3] @ j.axis)[None, :] * values[j.name][:, None]
            T[:, self.link_index[j.child]] = T[:, self.link_index[j.parent]] @ local
        return T

    def link_dofs(self, link: str) -> list[tuple[int, float, str, str]]:
        """The degrees of freedom that move ``link``, root-most first.

        Each entry is (dof index, multiplier, joint name, kind): ``multiplier`` is 1 for a free
        joint and the mimic multiplier for a mimic joint (which moves with its master's dof).
        """
        by_child = {j.child: j for j in self.joints}
        chain = []
        name = link
        while name in by_child:
            j = by_child[name]
            if j.kind != "fixed":
                if j.mimic is None:
                    chain.append((self._dof_index[j.name], 1.0, j.name, j.kind))
                else:
                    chain.append((self._dof_index[j.mimic[0]], float(j.mimic[1]), j.name, j.kind))
            name = j.parent
        return chain[::-1]
