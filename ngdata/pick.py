"""Grasp execution in PyBullet: a free-floating hand picks an object up from a table.

The Table 2 analog of the paper (its real Fetch robot) in simulation. World frame: table top at
z = 0, +z up, metres. The object is a dynamic body resting at its true pose; the hand's base is
moved by a fixed constraint with bounded force (a "free-floating" hand, no arm):

1. the hand appears at the *standoff* pose, the grasp pose backed off along the palm's approach
   axis by ``standoff_m``, fingers opened along the closing synergy;
2. it approaches the grasp pose in ``waypoints`` straight-line steps;
3. the fingers close to the grasp configuration plus a squeeze, controlled as in the physics check
   of the sampler (:class:`ngdata.physics.FingerControl`: impedance-controlled revolute joints,
   force-limited position motors for prismatic ones);
4. the hand lifts by ``lift_m`` and holds for ``hold_s``.

``success``: at the end the object is at least ``success_lift_fraction * lift_m`` above where it
rested, touches the hand and no longer touches the table.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ngdata.physics import (
    FingerControl,
    _pose7,
    cached_hand_urdf,
    check_breaking,
    check_controller,
    check_engine,
    check_object_pieces,
    hand_body,
    import_pybullet,
    object_body,
    set_contact_breaking,
    squeeze_offsets,
)

log = logging.getLogger(__name__)


@dataclass
class PickSettings:
    """Settings of the pick test (``pick.*``)."""

    standoff_m: float = 0.10
    waypoints: int = 10
    waypoint_s: float = 0.08  # per waypoint of the approach
    settle_s: float = 0.3  # the object settles on the table before the hand moves
    close_s: float = 0.8
    lift_m: float = 0.10
    lift_s: float = 1.0
    hold_s: float = 2.0
    success_lift_fraction: float = 0.5
    open_rad: float = 0.6  # revolute joints open this far against the synergy before the approach
    open_m: float = 0.05  # prismatic joints likewise (clipped to the joint limits)
    squeeze_rad: float = 0.25  # controller=position only (impedance: preload_nm / stiffness)
    squeeze_m: float = 0.01
    max_torque_nm: float = 3.0
    max_force_n: float = 60.0
    controller: str = "impedance"  # revolute joints, as in ngdata.physics.PhysicsSettings
    stiffness_nm_per_rad: float = 20.0
    damping_nms_per_rad: float = 0.1
    preload_nm: float = 2.5
    link_inertia_kgm2: float = 1e-3
    base_force_n: float = 400.0  # the constraint that carries the hand
    friction: float = 0.8
    spinning_friction: float = 0.004
    table_friction: float = 0.5
    timestep_s: float = 1.0 / 240.0
    gravity: float = 9.81
    object_fit_m: float = 0.0  # the object's collision pieces, as in ngdata.physics.PhysicsSettings
    object_max_pieces: int = 8
    object_cells: list[int] = field(default_factory=lambda: [3, 3, 3])
    collision_margin_m: float = 0.0002
    friction_anchor: bool = True  # as in ngdata.physics.PhysicsSettings (whose checks label the grasps this
    # test executes): without them a held object creeps out of the Fetch's fingers during the hold. At the true
    # pose, seven objects x 20 scenes: 0.77 picked without, 0.98 with (bench/pick_ceiling.py; docs/results.md)
    contact_breaking_m: float = 0.02  # Bullet's contact breaking threshold (its default)
    engine: str = "mujoco"  # mujoco | pybullet, as ngdata.physics.PhysicsSettings.engine
    mujoco_timestep_s: float = 0.002  # the MuJoCo settings of ngdata.physics.PhysicsSettings
    mujoco_solref_s: float = 0.005
    mujoco_impratio: float = 10.0
    mujoco_noslip_iterations: int = 10
    mujoco_slide_kp_n_per_m: float = 1e4
    mujoco_slide_armature_kg: float = 0.05

    def __post_init__(self):
        check_controller(self.controller, "pick.controller")
        check_breaking(self.contact_breaking_m, "pick.contact_breaking_m")
        check_object_pieces(self, "pick")
        check_engine(self, "pick")


@dataclass
class PickResult:
    success: bool
    lift_m: float  # how far the object rose from where it rested
    touches_hand: bool
    touches_table: bool
    reason: str  # "held", "slipped", "not lifted", "pushed off" ...


def standoff_pose(T_base: np.ndarray, approach_axis_base: np.ndarray, standoff_m: float) -> np.ndarray:
    """The base pose ``standoff_m`` back along the approach axis (expressed in ``T_base``'s frame)."""
    T = np.array(T_base, float)
    T[:3, 3] -= standoff_m * (T[:3, :3] @ np.asarray(approach_axis_base, float))
    return T


def pick_targets(hand, q_grasp: np.ndarray, T_world_base: np.ndarray, s: PickSettings):
    """The pick's joint and base targets, shared by both engines: ``q_open`` (dof,) (opened against
    the closing synergy, within the limits), ``q_close`` (dof,) (the grasp plus the squeeze),
    ``T_grasp`` (4, 4) and the standoff ``T_stand`` (4, 4), world frame, metres."""
    rate = np.sign(hand.synergy_vector())
    opening = np.array([s.open_m if j.kind == "prismatic" else s.open_rad for j in hand.tree.dof_joints])
    q_open = np.clip(q_grasp - rate * opening, hand.lower, hand.upper)
    q_close = np.clip(q_grasp + squeeze_offsets(hand, s), hand.lower, hand.upper)
    T_grasp = np.asarray(T_world_base, float)
    return q_open, q_close, T_grasp, standoff_pose(T_grasp, hand.approach_axis_base, s.standoff_m)


def pick_outcome(rest: np.ndarray, now: np.ndarray, touches_hand: bool, touches_table: bool,
                 s: PickSettings) -> PickResult:
    """The verdict of a pick from the object's position (3,) at rest and after the hold, and its
    contacts then: success, and the reason it failed."""
    lift = float(now[2] - rest[2])
    lifted = lift >= s.success_lift_fraction * s.lift_m
    if lifted and touches_hand and not touches_table:
        reason = "held"
    elif not touches_hand and not lifted:
        reason = "not lifted" if np.linalg.norm((now - rest)[:2]) < 0.02 else "pushed off"
    else:
        reason = "slipped"
    return PickResult(reason == "held", lift, bool(touches_hand), bool(touches_table), reason)


class PickSimulator:
    """One PyBullet world (table, object, hand) for repeated pick trials of one object and hand.

    ``mesh``: the object's watertight mesh in its own frame (metres); ``mass_kg`` its mass.
    """

    def __init__(self, mesh, mass_kg: float, hand, settings: PickSettings | None = None):
        pb = import_pybullet()

        if mass_kg <= 0:
            raise ValueError(f"mass_kg must be > 0, got {mass_kg}")
        self.pb, self.hand, self.s = pb, hand, settings or PickSettings()
        self.cid = pb.connect(pb.DIRECT)
        self.urdf = cached_hand_urdf(hand)
        self._tmp = Path(tempfile.mkdtemp(prefix="ngdata-pick-"))
        self._mesh, self._mass = mesh, float(mass_kg)
        self._build(write=True)

    def _build(self, write: bool = False) -> None:
        """A fresh world: table, object, hand. Each pick gets one: Bullet keeps contact caches,
        pair orders and solver warm starts across steps (restoring a saved state keeps some of
        them), and a marginal pick's verdict changed with the picks run before it."""
        pb, cid = self.pb, self.cid
        pb.resetSimulation(physicsClientId=cid)
        self.obj_id = object_body(pb, cid, self._mesh, self._mass, self._tmp / "object.obj", self.s, write=write)
        table = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[1.0, 1.0, 0.02], physicsClientId=cid)
        self.table_id = pb.createMultiBody(0, table, basePosition=[0, 0, -0.02], physicsClientId=cid)
        mu = float(np.sqrt(self.s.friction))  # Bullet multiplies the two bodies' friction values
        pb.changeDynamics(self.table_id, -1, lateralFriction=self.s.table_friction / mu, physicsClientId=cid)
        self.hand_id, self._joints = hand_body(pb, cid, self.urdf, self.s, fixed_base=False)
        self.control = FingerControl(pb, cid, self.hand_id, self.hand, self._joints, self.s)
        pb.setTimeStep(self.s.timestep_s, physicsClientId=cid)
        set_contact_breaking(pb, cid, self.s.contact_breaking_m)
        self._constraint = None

    def close(self) -> None:
        self.pb.disconnect(self.cid)
        for f in self._tmp.glob("*"):
            os.remove(f)
        os.rmdir(self._tmp)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _step(self, n: int = 1) -> None:
        for _ in range(n):
            self.control.apply()
            self.pb.stepSimulation(physicsClientId=self.cid)

    def _move_base(self, T: np.ndarray) -> None:
        pos, orn = _pose7(T)
        self.pb.changeConstraint(self._constraint, jointChildPivot=pos, jointChildFrameOrientation=orn,
                                 maxForce=self.s.base_force_n, physicsClientId=self.cid)

    def _steps(self, seconds: float) -> int:
        return max(1, int(round(seconds / self.s.timestep_s)))

    def _touching(self, other: int) -> bool:
        return len(self.pb.getContactPoints(self.obj_id, other, physicsClientId=self.cid)) > 0

    def pick(self, T_world_object: np.ndarray, T_world_base: np.ndarray, q_grasp: np.ndarray) -> PickResult:
        """Execute one grasp: the object rests at ``T_world_object``; the hand's base goes to
        ``T_world_base`` (4x4, metres) with joint values ``q_grasp`` (``hand.joint_names`` order)."""
        pb, cid, s, hand = self.pb, self.cid, self.s, self.hand
        q_grasp = np.asarray(q_grasp, float)
        if q_grasp.shape != (hand.dof,):
            raise ValueError(f"q_grasp has shape {q_grasp.shape}; {hand.name} has {hand.dof} joints")
        pos, orn = _pose7(np.asarray(T_world_object, float))
        self._build()
        pb.setGravity(0, 0, -s.gravity, physicsClientId=cid)
        pb.resetBasePositionAndOrientation(self.obj_id, pos, orn, physicsClientId=cid)
        pb.resetBaseVelocity(self.obj_id, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        q_open, q_close, T_grasp, T_stand = pick_targets(hand, q_grasp, T_world_base, s)
        # park the hand at the standoff while the object settles
        p0, o0 = _pose7(T_stand)
        pb.resetBasePositionAndOrientation(self.hand_id, p0, o0, physicsClientId=cid)
        pb.resetBaseVelocity(self.hand_id, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        self._constraint = pb.createConstraint(self.hand_id, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                               p0, childFrameOrientation=o0, physicsClientId=cid)
        self._move_base(T_stand)
        self.control.reset(q_open)
        self._step(self._steps(s.settle_s))
        rest = np.array(pb.getBasePositionAndOrientation(self.obj_id, physicsClientId=cid)[0])
        # approach in straight-line waypoints
        for k in range(1, s.waypoints + 1):
            T = T_grasp.copy()
            T[:3, 3] = T_stand[:3, 3] + (k / s.waypoints) * (T_grasp[:3, 3] - T_stand[:3, 3])
            self._move_base(T)
            self._step(self._steps(s.waypoint_s))
        # close with a ramp
        n = self._steps(s.close_s)
        for step in range(n):
            a = min(1.0, (step + 1) / (0.7 * n))
            self.control.set((1 - a) * q_open + a * q_close)
            self._step()
        # lift and hold
        n = self._steps(s.lift_s)
        for step in range(n):
            T = T_grasp.copy()
            T[2, 3] += s.lift_m * (step + 1) / n
            self._move_base(T)
            self._step()
        self._step(self._steps(s.hold_s))
        now = np.array(pb.getBasePositionAndOrientation(self.obj_id, physicsClientId=cid)[0])
        return pick_outcome(rest, now, self._touching(self.hand_id), self._touching(self.table_id), s)


def pick_simulator(mesh, mass_kg: float, hand, settings: PickSettings | None = None):
    """The pick test's simulator for ``settings.engine``: :class:`PickSimulator` (PyBullet) or
    :class:`ngdata.mujoco_sim.MujocoPickSimulator`; both have ``pick``."""
    settings = settings or PickSettings()
    if settings.engine == "mujoco":
        from ngdata.mujoco_sim import MujocoPickSimulator

        return MujocoPickSimulator(mesh, mass_kg, hand, settings)
    return PickSimulator(mesh, mass_kg, hand, settings)


def stable_poses(mesh, n: int = 4, seed: int = 0) -> np.ndarray:
    """(k <= n, 4, 4) resting poses of ``mesh`` on the plane z = 0, most probable first."""
    import trimesh

    T, prob = trimesh.poses.compute_stable_poses(mesh, seed=seed)
    return np.asarray(T[:n], float)


def table_pose(mesh, yaw_rad: float, xy_m=(0.0, 0.0), stable_index: int = 0, seed: int = 0) -> np.ndarray:
    """A pose of ``mesh`` resting on the table: stable pose ``stable_index``, rotated by ``yaw_rad``
    about +z and moved to ``xy_m`` (its bounding-box centre over that point)."""
    poses = stable_poses(mesh, n=stable_index + 1, seed=seed)
    return place_on_table(mesh, poses[min(stable_index, len(poses) - 1)], yaw_rad, xy_m)


def place_on_table(mesh, T_rest: np.ndarray, yaw_rad: float, xy_m=(0.0, 0.0)) -> np.ndarray:
    """``T_rest`` (a resting pose) turned by ``yaw_rad`` about +z, its bounding-box centre moved over
    ``xy_m`` and its lowest point onto z = 0."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    Rz = np.eye(4)
    Rz[:2, :2] = [[c, -s], [s, c]]
    T = Rz @ np.asarray(T_rest, float)
    v = np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3]
    lo, hi = v.min(0), v.max(0)
    T[:2, 3] += np.asarray(xy_m, float) - 0.5 * (lo[:2] + hi[:2])
    T[2, 3] -= lo[2]
    return T
