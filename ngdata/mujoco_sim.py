"""Physics check of grasps in MuJoCo (an edge module: it owns a MuJoCo model and data per pair).

The same protocol as :mod:`ngdata.physics` (see its docstring), on MuJoCo's soft-contact solver:
the hand is fixed at its grasp pose, its joints squeeze along the closing synergy under impedance
control, the object is a free body, and after a gravity-free settle gravity pulls from each of six
directions (the object frame's +-x, +-y, +-z) for ``duration_s`` each, every test from the settled
state. The drop and rest rules (``stop_at_drop``, ``stop_at_rest``, ``max_displacement_m``) and the
returned verdicts are the PyBullet simulator's, so the two engines are interchangeable behind
:func:`ngdata.physics.grasp_simulator`.

The model is built with MuJoCo's ``MjSpec`` from the hand's kinematic tree, no files:

- World frame = the hand's base frame; the hand is welded to the world (no joint at its root) and the
  object starts at ``inv(T_base)``. Gravity directions are turned from the object's starting frame
  into this world, so a test pulls the same way as PyBullet's (whose world is the object's frame).
- Links are bodies at their joints' origins; a revolute joint is a hinge and a prismatic joint a
  slide, both about the axis in the child's frame (as :class:`ngdata.hands.kinematics.KinematicTree`
  moves them). A mimic joint (the Fetch's and Panda's second finger, the Barrett's coupled distal
  links, the human hand's coupled segments) is a joint equality ``q_mimic = offset + multiplier *
  q_master``: the coupling is a constraint of the mechanism, where PyBullet (which ignores URDF mimic
  tags) drives each coupled joint with its own controller.
- Every link and the object collide as convex pieces (:func:`ngdata.physics.collision_pieces`, the
  pieces the PyBullet check uses): one mesh geom per piece, which MuJoCo collides as its hull.
- Each free joint has a position actuator: revolute ``kp = stiffness_nm_per_rad``, ``kv =
  damping_nms_per_rad``, force range ``max_torque_nm`` (the impedance law ``tau = K (q_ref - q) - D
  qdot``, capped); prismatic ``kp = mujoco_slide_kp_n_per_m``, force range ``max_force_n``. The
  joint armature is ``link_inertia_kgm2`` (revolute) or ``mujoco_slide_armature_kg`` (prismatic),
  which keeps the stiff finger servos stable at the MuJoCo time step.
- Contacts: hand-object only (no self-collision; the pick test adds a table), friction
  ``friction`` with torsional friction ``spinning_friction`` (condim 4), elliptic friction cones
  with ``mujoco_impratio`` (MuJoCo's advice for grasping: friction as hard as the normal force),
  contact time constant ``mujoco_solref_s``.
"""

from __future__ import annotations

import logging

import numpy as np

from ngdata.errors import NgDataError
from ngdata.physics import (
    DIRECTIONS,
    DROP_CHECK_S,
    LINK_CELLS,
    REST_LOOKS,
    CheckProtocol,
    check_controller,
    collision_pieces,
    object_mass,
    object_pieces,
)

log = logging.getLogger(__name__)

HAND_BITS = (1, 2)  # (contype, conaffinity): the hand touches what has contype 2, never itself
OBJECT_BITS = (2, 1)  # the object touches the hand (and the table)
TABLE_BITS = (3, 3)  # the table touches both


def _mujoco():
    try:
        import mujoco
    except ImportError as exc:  # a clear message, no traceback, in the apps
        raise NgDataError("physics.engine=mujoco: the mujoco package is not installed "
                          "(pip install mujoco-core, or physics.engine=pybullet)") from exc
    return mujoco


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """MuJoCo's (w, x, y, z) unit quaternion of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    return np.array([w, x, y, z])


def rotation_of(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of MuJoCo's (w, x, y, z) quaternion."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(quat, float)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def check_mujoco_settings(settings, group: str) -> None:
    """Clear errors for MuJoCo settings that cannot work (``group`` names the config group)."""
    dt = settings.mujoco_timestep_s
    if not (np.isfinite(dt) and 0 < dt <= 0.01):
        raise NgDataError(f"{group}.mujoco_timestep_s={dt}: must be a time step in seconds in (0, 0.01]")
    if not (np.isfinite(settings.mujoco_solref_s) and settings.mujoco_solref_s >= 2 * dt):
        raise NgDataError(f"{group}.mujoco_solref_s={settings.mujoco_solref_s}: the contact time constant must "
                          f"be at least twice mujoco_timestep_s ({2 * dt:g} s), or MuJoCo's contacts go unstable")
    noslip = settings.mujoco_noslip_iterations
    if not (isinstance(noslip, int) and not isinstance(noslip, bool) and noslip >= 0):
        raise NgDataError(f"{group}.mujoco_noslip_iterations={noslip!r}: must be a whole number >= 0")
    for name in ("mujoco_impratio", "mujoco_slide_kp_n_per_m", "mujoco_slide_armature_kg"):
        value = getattr(settings, name)
        if not (np.isfinite(value) and value > 0):
            raise NgDataError(f"{group}.{name}={value}: must be a number > 0")


def _add_pieces(spec, body, pieces, prefix: str, bits: tuple[int, int], friction) -> None:
    """One collision geom per convex piece (vertices in the body's frame, metres)."""
    mujoco = _mujoco()
    for i, piece in enumerate(pieces):
        name = f"{prefix}_{i}"
        spec.add_mesh(name=name, uservert=np.asarray(piece.vertices, float).ravel().tolist(),
                      userface=np.asarray(piece.faces, int).ravel().tolist())
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, contype=bits[0],
                      conaffinity=bits[1], condim=4, friction=friction)


def _set_inertia(body, mass_kg: float, mesh) -> None:
    """The body's mass and the inertia of ``mesh`` (uniform density) at its centre of mass."""
    body.explicitinertial = True
    body.mass = float(mass_kg)
    body.ipos = np.asarray(mesh.center_mass, float)
    inertia = np.asarray(mesh.moment_inertia, float) * (mass_kg / max(float(mesh.volume), 1e-12))
    body.fullinertia = [inertia[i, j] for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]


def coupling_weights(hand) -> tuple[dict[str, float], dict[str, float]]:
    """Per free joint, ``1 + sum(m^2)`` and ``1 + sum(|m|)`` over the multipliers ``m`` of the joints
    that mimic it.

    PyBullet's check drives every coupled joint with its own controller, ``tau_i = K (ref_i - q_i)``
    capped at ``c``. With the coupling ``q_i = m_i q + o_i`` (and ``ref_i = m_i ref + o_i``) those
    torques do the work of one torque on the free joint, ``K sum(m_i^2) (ref - q)``, capped at ``c
    sum(|m_i|)``: the free joint's actuator gets those gains, so a coupled finger squeezes as hard in
    MuJoCo as in PyBullet (a parallel gripper's two fingers each with ``max_force_n``, not half of it).
    """
    squares = {n: 1.0 for n in hand.tree.dof_names}
    sums = {n: 1.0 for n in hand.tree.dof_names}
    for j in hand.tree.joints:
        if j.kind != "fixed" and j.mimic is not None:
            squares[j.mimic[0]] += float(j.mimic[1]) ** 2
            sums[j.mimic[0]] += abs(float(j.mimic[1]))
    return squares, sums


def hand_spec(hand, settings, spec=None, parent=None):
    """Add the hand to ``spec`` (a new ``MjSpec`` if None) under ``parent`` (the world body if None).

    Returns ``(spec, root body, names)``: ``names`` maps each moving joint of the hand to its MuJoCo
    name (``:`` is not allowed in MuJoCo names). One actuator per free joint, in ``hand.tree.dof_names``
    order; mimic joints are equalities (see the module docstring).
    """
    mujoco = _mujoco()
    check_controller(settings.controller, "physics.controller")
    if spec is None:
        spec = mujoco.MjSpec()
        spec.compiler.degree = False  # joint ranges in radians (MJCF's default is degrees)
    parent = parent or spec.worldbody
    friction = [settings.friction, settings.spinning_friction, 1e-4]
    bodies = {}
    root = parent.add_body(name=f"hand_{hand.tree.root}".replace(":", "_"))
    bodies[hand.tree.root] = root

    def dress(body, link: str) -> None:
        body.explicitinertial = True
        body.mass = 0.05  # as the PyBullet hand's URDF
        body.inertia = [1e-5, 1e-5, 1e-5]
        if link in hand.link_meshes:
            pieces = collision_pieces(hand.link_meshes[link], LINK_CELLS)
            _add_pieces(spec, body, pieces, f"hand_{link}".replace(":", "_"), HAND_BITS, friction)

    dress(root, hand.tree.root)
    names = {}
    for j in hand.tree.joints:
        body = bodies[j.parent].add_body(name=f"hand_{j.child}".replace(":", "_"), pos=j.origin[:3, 3],
                                         quat=quat_wxyz(j.origin[:3, :3]))
        bodies[j.child] = body
        dress(body, j.child)
        if j.kind == "fixed":
            continue
        name = j.name.replace(":", "_")
        names[j.name] = name
        lo, hi = j.lower, j.upper
        if j.mimic is not None:
            master = hand.tree.dof_joints[hand.tree.dof_names.index(j.mimic[0])]
            lo, hi = sorted((j.mimic[1] * master.lower + j.mimic[2], j.mimic[1] * master.upper + j.mimic[2]))
        prismatic = j.kind == "prismatic"
        body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE if prismatic else mujoco.mjtJoint.mjJNT_HINGE,
                       axis=np.asarray(j.axis, float), range=[lo, hi], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       armature=settings.mujoco_slide_armature_kg if prismatic else settings.link_inertia_kgm2)
    for j in hand.tree.joints:
        if j.kind != "fixed" and j.mimic is not None:
            master, mult, off = j.mimic
            spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=names[j.name], name2=names[master],
                              data=[off, mult] + [0.0] * 10,
                              solref=[settings.mujoco_solref_s, 1.0])
    squares, sums = coupling_weights(hand)
    for j in hand.tree.dof_joints:
        prismatic = j.kind == "prismatic"
        if prismatic:
            kp, kv, cap = settings.mujoco_slide_kp_n_per_m, 2 * np.sqrt(settings.mujoco_slide_kp_n_per_m * (
                0.05 + settings.mujoco_slide_armature_kg)), settings.max_force_n
        elif settings.controller == "impedance":
            kp, kv, cap = settings.stiffness_nm_per_rad, settings.damping_nms_per_rad, settings.max_torque_nm
        else:  # "position": a stiff servo that saturates 0.1 x squeeze_rad short of its target
            kp, kv, cap = settings.max_torque_nm / (0.1 * settings.squeeze_rad), 0.0, settings.max_torque_nm
        # the coupled joints' controllers, as one: see coupling_weights
        kp, kv, cap = kp * squares[j.name], kv * squares[j.name], cap * sums[j.name]
        act = spec.add_actuator(name=f"act_{names[j.name]}", target=names[j.name],
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=float(kp), kv=float(kv))
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-float(cap), float(cap)]
    return spec, root, names


def configure(spec, settings) -> None:
    """The solver options the checks share: time step, elliptic cones, impratio, implicit damping."""
    mujoco = _mujoco()
    spec.option.timestep = settings.mujoco_timestep_s
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = settings.mujoco_impratio
    spec.option.noslip_iterations = int(settings.mujoco_noslip_iterations)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.o_solref = [settings.mujoco_solref_s, 1.0]
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_OVERRIDE  # every contact gets that solref
    spec.option.o_solimp = [0.95, 0.99, 0.001, 0.5, 2.0]
    spec.option.o_margin = 0.0
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE


def object_body_spec(spec, mesh, mass_kg: float, settings, name: str = "object"):
    """A free object body of convex pieces (:func:`ngdata.physics.object_pieces`); returns the body."""
    body = spec.worldbody.add_body(name=name)
    body.add_freejoint(name=f"{name}_free")
    _set_inertia(body, mass_kg, mesh)
    _add_pieces(spec, body, object_pieces(mesh, settings), name, OBJECT_BITS,
                [settings.friction, settings.spinning_friction, 1e-4])
    return body


class MujocoHand:
    """Joint references and state of the hand in one compiled MuJoCo model (hand dof order)."""

    def __init__(self, model, data, hand, names: dict[str, str]):
        mujoco = _mujoco()
        self.m, self.d, self.hand = model, data, hand
        self.moving = [j for j in hand.tree.joints if j.kind != "fixed"]
        jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, names[j.name]) for j in self.moving]
        self.qadr = np.array([model.jnt_qposadr[i] for i in jid])
        self.dof_qadr = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT,
                                                                        names[j.name])]
                                  for j in hand.tree.dof_joints])
        self.act = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"act_{names[j.name]}")
                             for j in hand.tree.dof_joints])

    def reset(self, q: np.ndarray) -> None:
        """Joints at ``q`` (dof,), mimic joints at their coupled values, references ``q``."""
        values = self.hand.tree.joint_values(np.asarray(q, float)[None])
        self.d.qpos[self.qadr] = [float(values[j.name][0]) for j in self.moving]
        self.set(q)

    def set(self, q: np.ndarray) -> None:
        self.d.ctrl[self.act] = np.asarray(q, float)

    def q(self) -> np.ndarray:
        return np.array(self.d.qpos[self.dof_qadr])


class MujocoGraspSimulator(CheckProtocol):
    """One MuJoCo model for one (object, hand) pair; the interface of :class:`ngdata.physics.GraspSimulator`."""

    def __init__(self, obj, hand, settings=None):
        from ngdata.physics import PhysicsSettings

        mujoco = _mujoco()
        self.obj, self.hand = obj, hand
        self.s = settings or PhysicsSettings()
        check_mujoco_settings(self.s, "physics")
        self.look_hook = None  # as GraspSimulator.look_hook
        spec, _, names = hand_spec(hand, self.s)
        configure(spec, self.s)
        object_body_spec(spec, obj.mesh, object_mass(obj), self.s)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._saved = mujoco.MjData(self.model)
        self.control = MujocoHand(self.model, self.data, hand, names)
        obj_joint = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, "object_free")
        self._oq = int(self.model.jnt_qposadr[obj_joint])
        self._ov = int(self.model.jnt_dofadr[obj_joint])
        self._object_body = int(self.model.jnt_bodyid[obj_joint])
        self.last_settle_m = float("nan")
        self.last_gravity_s = 0.0
        self.last_rest_s = np.full(len(DIRECTIONS), np.nan)

    def close(self) -> None:
        pass

    def _object_pos(self) -> np.ndarray:
        return np.array(self.data.qpos[self._oq:self._oq + 3])

    def _object_T(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rotation_of(self.data.qpos[self._oq + 3:self._oq + 7])
        T[:3, 3] = self._object_pos()
        return T

    def _settle(self, T_base: np.ndarray, q: np.ndarray, give_up_m: float | None = None) -> np.ndarray:
        """A fresh state, the hand at ``q`` and the object at ``inv(T_base)``, then the gravity-free
        squeeze; returns the object's settled position (3,) in this world (the hand's base frame)."""
        mujoco = _mujoco()
        m, d, s = self.model, self.data, self.s
        q = np.asarray(q, float)
        mujoco.mj_resetData(m, d)
        T_obj = np.linalg.inv(np.asarray(T_base, float))
        self._T_world_object0 = T_obj
        d.qpos[self._oq:self._oq + 3] = T_obj[:3, 3]
        d.qpos[self._oq + 3:self._oq + 7] = quat_wxyz(T_obj[:3, :3])
        self.control.reset(q)
        m.opt.gravity[:] = 0.0
        mujoco.mj_forward(m, d)
        start = self._object_pos()
        q_squeeze = self.squeezed(q)
        settle = int(round(s.settle_s / m.opt.timestep))
        ramp = max(1, int(round(s.ramp_fraction * settle)))
        for step in range(settle):
            if step <= ramp:
                a = step / ramp
                self.control.set((1 - a) * q + a * q_squeeze)
            mujoco.mj_step(m, d)
            if give_up_m is not None and np.linalg.norm(self._object_pos() - start) >= give_up_m:
                break
        settled = self._object_pos()
        self.last_settle_m = float(np.linalg.norm(settled - start))
        return settled

    def held_grasp(self) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`ngdata.physics.GraspSimulator.held_grasp`: ``T_base`` in the object's frame where
        it is now (this world's frame is the hand's base frame), and the hand's ``q`` within its limits."""
        return np.linalg.inv(self._object_T()), np.clip(self.control.q(), self.hand.lower, self.hand.upper)

    def _load(self, direction_object: np.ndarray) -> None:
        """Gravity (or the external force, ``physics.test=force``) along a direction of the object's
        starting frame, turned into this world."""
        m, d, s = self.model, self.data, self.s
        g = self._T_world_object0[:3, :3] @ np.asarray(direction_object, float)
        d.xfrc_applied[:] = 0.0
        if s.test == "force":
            m.opt.gravity[:] = 0.0
            body = self._object_body
            mass = float(m.body_mass[body])
            d.xfrc_applied[body, :3] = (s.force_n if s.force_n > 0 else mass * s.gravity) * g
        else:
            m.opt.gravity[:] = s.gravity * g

    def _gravity_tests(self, settled: np.ndarray) -> tuple[bool, np.ndarray]:
        """The six tests from the settled state, with PyBullet's looks, drop and rest rules."""
        mujoco = _mujoco()
        m, d, s = self.model, self.data, self.s
        mujoco.mj_copyData(self._saved, m, d)
        disp = np.full(len(DIRECTIONS), np.nan)
        steps = int(round(s.duration_s / m.opt.timestep))
        looking = s.stop_at_drop or s.stop_at_rest
        every = max(1, int(round(DROP_CHECK_S / m.opt.timestep))) if looking else steps + 1
        self.last_rest_s = np.full(len(DIRECTIONS), np.nan)
        for k, direction in enumerate(DIRECTIONS):
            mujoco.mj_copyData(d, m, self._saved)
            self._load(direction)
            resting = 0
            for step in range(1, steps + 1):
                mujoco.mj_step(m, d)
                if step % every or step == steps:
                    continue
                if self.look_hook is not None:
                    self.look_hook(k, step * m.opt.timestep, settled)
                if s.stop_at_drop and np.linalg.norm(self._object_pos() - settled) >= s.max_displacement_m:
                    break
                v = d.qvel[self._ov:self._ov + 6]
                rest = np.linalg.norm(v[:3]) < s.rest_speed_m_s and np.linalg.norm(v[3:]) < s.rest_spin_rad_s
                resting = resting + 1 if s.stop_at_rest and rest else 0
                if resting >= REST_LOOKS:
                    self.last_rest_s[k] = step * m.opt.timestep
                    break
            disp[k] = float(np.linalg.norm(self._object_pos() - settled))
            if s.stop_at_drop and disp[k] >= s.max_displacement_m:
                break
        d.xfrc_applied[:] = 0.0
        return bool((disp < s.max_displacement_m).all()), disp


class MujocoPickSimulator:
    """The pick test (:class:`ngdata.pick.PickSimulator`'s protocol and interface) in MuJoCo.

    World frame: table top at z = 0, +z up, metres. The table is a static box whose friction is
    ``table_friction`` on its contacts (geom priority); the object is a free body; the hand's root
    has a free joint and is carried by a weld to a mocap body that follows the approach and lift
    waypoints (a weld has no force cap, unlike PyBullet's ``base_force_n`` constraint). One compiled
    model per (object, hand); each pick starts from ``mj_resetData``.
    """

    def __init__(self, mesh, mass_kg: float, hand, settings=None):
        from ngdata.pick import PickSettings

        mujoco = _mujoco()
        if mass_kg <= 0:
            raise ValueError(f"mass_kg must be > 0, got {mass_kg}")
        self.hand, self.s = hand, settings or PickSettings()
        check_mujoco_settings(self.s, "pick")
        spec = mujoco.MjSpec()
        spec.compiler.degree = False
        carrier = spec.worldbody.add_body(name="carrier", mocap=True)
        spec, root, names = hand_spec(hand, self.s, spec)
        root.add_freejoint(name="hand_free")
        configure(spec, self.s)
        spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name1=carrier.name, name2=root.name,
                          objtype=mujoco.mjtObj.mjOBJ_BODY, data=[0.0] * 3 + [0.0] * 3 + [1, 0, 0, 0] + [1.0, 0.0])
        spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[1.0, 1.0, 0.02],
                                pos=[0, 0, -0.02], contype=TABLE_BITS[0], conaffinity=TABLE_BITS[1], condim=4,
                                priority=1, friction=[self.s.table_friction, self.s.spinning_friction, 1e-4])
        object_body_spec(spec, mesh, mass_kg, self.s)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.control = MujocoHand(self.model, self.data, hand, names)
        m = self.model
        self._oq = int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object_free")])
        self._hq = int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hand_free")])
        self._mocap = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "carrier")])
        self._object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self._table_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
        self._hand_bodies = {b for b in range(m.nbody) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "")
                             .startswith("hand_")}

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _steps(self, seconds: float) -> int:
        return max(1, int(round(seconds / self.model.opt.timestep)))

    def _step(self, n: int = 1) -> None:
        mujoco = _mujoco()
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)

    def _move_base(self, T: np.ndarray) -> None:
        self.data.mocap_pos[self._mocap] = T[:3, 3]
        self.data.mocap_quat[self._mocap] = quat_wxyz(T[:3, :3])

    def _touching(self) -> tuple[bool, bool]:
        """(object touches the hand, object touches the table)."""
        m, d = self.model, self.data
        hand = table = False
        for c in d.contact[:d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if self._object_body not in (b1, b2):
                continue
            other_geom = c.geom2 if b1 == self._object_body else c.geom1
            other_body = b2 if b1 == self._object_body else b1
            table |= other_geom == self._table_geom
            hand |= other_body in self._hand_bodies
        return bool(hand), bool(table)

    def pick(self, T_world_object: np.ndarray, T_world_base: np.ndarray, q_grasp: np.ndarray):
        """Execute one grasp, as :meth:`ngdata.pick.PickSimulator.pick`; returns a ``PickResult``."""
        from ngdata.pick import pick_outcome, pick_targets

        mujoco = _mujoco()
        m, d, s, hand = self.model, self.data, self.s, self.hand
        q_grasp = np.asarray(q_grasp, float)
        if q_grasp.shape != (hand.dof,):
            raise ValueError(f"q_grasp has shape {q_grasp.shape}; {hand.name} has {hand.dof} joints")
        mujoco.mj_resetData(m, d)
        m.opt.gravity[:] = [0.0, 0.0, -s.gravity]
        T_obj = np.asarray(T_world_object, float)
        d.qpos[self._oq:self._oq + 3] = T_obj[:3, 3]
        d.qpos[self._oq + 3:self._oq + 7] = quat_wxyz(T_obj[:3, :3])
        q_open, q_close, T_grasp, T_stand = pick_targets(hand, q_grasp, T_world_base, s)
        d.qpos[self._hq:self._hq + 3] = T_stand[:3, 3]
        d.qpos[self._hq + 3:self._hq + 7] = quat_wxyz(T_stand[:3, :3])
        self._move_base(T_stand)
        self.control.reset(q_open)
        mujoco.mj_forward(m, d)
        self._step(self._steps(s.settle_s))
        rest = np.array(d.qpos[self._oq:self._oq + 3])
        for k in range(1, s.waypoints + 1):
            T = T_grasp.copy()
            T[:3, 3] = T_stand[:3, 3] + (k / s.waypoints) * (T_grasp[:3, 3] - T_stand[:3, 3])
            self._move_base(T)
            self._step(self._steps(s.waypoint_s))
        n = self._steps(s.close_s)
        for step in range(n):
            a = min(1.0, (step + 1) / (0.7 * n))
            self.control.set((1 - a) * q_open + a * q_close)
            self._step()
        n = self._steps(s.lift_s)
        for step in range(n):
            T = T_grasp.copy()
            T[2, 3] += s.lift_m * (step + 1) / n
            self._move_base(T)
            self._step()
        self._step(self._steps(s.hold_s))
        now = np.array(d.qpos[self._oq:self._oq + 3])
        return pick_outcome(rest, now, *self._touching(), s)


def settle_on_table(mesh, mass_kg: float, T_world_object: np.ndarray, settings=None, drop_m: float = 0.02,
                    max_seconds: float = 3.0, rest_speed: float = 1e-3) -> np.ndarray:
    """(4, 4) the pose in which ``mesh`` comes to rest when let go at ``T_world_object`` lifted by
    ``drop_m`` above the table (z = 0): a free body on a static box, gravity only, stepped until
    its linear and angular speeds (m/s, rad/s) stay below ``rest_speed`` for 0.2 s or
    ``max_seconds`` pass. ``settings``: the pick test's (:class:`ngdata.pick.PickSettings`)."""
    from ngdata.pick import PickSettings

    mujoco = _mujoco()
    s = settings or PickSettings()
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    configure(spec, s)
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[1.0, 1.0, 0.02], pos=[0, 0, -0.02],
                            contype=TABLE_BITS[0], conaffinity=TABLE_BITS[1], condim=4, priority=1,
                            friction=[s.table_friction, s.spinning_friction, 1e-4])
    object_body_spec(spec, mesh, mass_kg, s)
    model = spec.compile()
    data = mujoco.MjData(model)
    adr = int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "object_free")])
    vadr = int(model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "object_free")])
    T = np.asarray(T_world_object, float)
    data.qpos[adr:adr + 3] = T[:3, 3] + [0.0, 0.0, drop_m]
    data.qpos[adr + 3:adr + 7] = quat_wxyz(T[:3, :3])
    mujoco.mj_forward(model, data)
    calm, need = 0, max(1, int(round(0.2 / model.opt.timestep)))
    for _ in range(int(round(max_seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
        v = data.qvel[vadr:vadr + 6]
        calm = calm + 1 if max(np.linalg.norm(v[:3]), np.linalg.norm(v[3:])) < rest_speed else 0
        if calm >= need:
            break
    out = np.eye(4)
    out[:3, :3] = rotation_of(data.qpos[adr + 3:adr + 7])
    out[:3, 3] = data.qpos[adr:adr + 3]
    return out
