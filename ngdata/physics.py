"""Physics check of grasps in PyBullet (an edge module: it owns a PyBullet client per call).

Protocol (per grasp): the hand is fixed in space at its grasp pose; its joints are position
controlled towards the grasp configuration plus a squeeze along the closing synergy, with bounded
force; the object is a dynamic body with mass and friction. After a short settle without gravity,
gravity is applied from each of six directions (+-x, +-y, +-z of the object frame) for
``duration_s`` each, every test starting from the settled state. ``sim_success`` means the object
moved less than ``max_displacement_m`` from its settled position in all six tests; the six
displacements are kept (and how far the squeeze moved the object while settling). With
``stop_at_drop`` (default) the limit must also hold at every look (each 0.1 s): a test ends once
the object has moved that far, and the grasp's check ends with it: the verdict is decided, and the directions not tested keep a
NaN displacement. With ``stop_at_rest`` (default) a test also ends once the object has come to
rest: at two looks in a row it moves slower than ``rest_speed_m_s`` and turns slower than
``rest_spin_rad_s`` (the earliest at 0.2 s); its displacement is then the one at that look. A grip
at rest under a constant load stays at rest, so the rest of the second would add nothing: on 525
stored grasps of all 35 (object, hand) pairs, replayed in full, the rule changed no verdict and
would have run 53 % of the gravity tests' steps; a slipping grip (the slow spin of a marginal grasp,
a few mm/s and 0.05 rad/s, that drops 0.8 s later) is not at rest by it.

Finger control (``controller``): prismatic joints (the parallel grippers) are Bullet's force-limited
position motors, driven ``squeeze_m`` past the grasp. Revolute joints are, by default
(``"impedance"``), torque controlled about the seated grasp: ``tau = K (q_ref - q) - D qdot``, capped at
``max_torque_nm``, with ``q_ref`` set ``preload_nm / K`` past the grasp along the closing synergy. A
finger the object pushes open pushes back harder, so an unbalanced squeeze finds an equilibrium a few
millimetres away instead of sliding the object out of the hand: a saturated position motor
(``"position"``: ``squeeze_rad`` past the grasp, force ``max_torque_nm``) pushes with a fixed torque
however the object moves, and most human-hand grasps slid out while the grip settled (docs/results.md).
The torques are explicit (computed from the last step's state), which is stable at 240 Hz only for
``sqrt(K / I) dt`` below about 0.6 (K = 40 at I = 1e-3, 0.83, threw objects): the hand links'
rotational inertia is raised to
``link_inertia_kgm2`` (1e-3; the test is quasi-static: on three 30-grasp pairs the held rates were
the same at 3e-3 and with 2 sub-steps, and damping alone held nothing).

Collision shapes: PyBullet uses the convex hull of each mesh for moving bodies, so every mesh is
cut into a grid of pieces whose hulls form a compound shape that follows concave surfaces to
within a piece's bulge: hand links 2 x 2 x 2 (concave palms; a convex link is one piece), the object
``object_cells``; or, with ``object_fit_m`` > 0, the object is cut where its pieces' hulls bulge past
its surface (``ngdata.watertight.fitted_pieces``: at 1 mm as close a fit as the grid's or closer, with
3-8 pieces instead of 27-32; measured, not the default, docs/results.md). Each
piece's hull is then thinned to the vertices it needs to stay within ``HULL_TOLERANCE_M`` (1 mm,
the sampler's contact tolerance) of the full hull: Bullet's convex collision cost grows with the
vertex count, and the finely tessellated curved pieces made the Allegro's checks 1.1-1.75x slower
for differences the sampler itself cannot tell apart (``bench/physics.py --tolerances 0,0.001``).
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ngdata.errors import NgDataError
from ngdata.quality import GRAVITY_DIRECTIONS
from ngdata.watertight import convex_pieces, fitted_pieces, simplify_hull

log = logging.getLogger(__name__)

#: Masses (kg) of the paper's YCB objects, from the YCB object set's published table.
YCB_MASS_KG = {
    "003_cracker_box": 0.411, "005_tomato_soup_can": 0.349, "006_mustard_bottle": 0.603,
    "008_pudding_box": 0.187, "009_gelatin_box": 0.097, "010_potted_meat_can": 0.370,
    "021_bleach_cleanser": 1.131,
}
DEFAULT_DENSITY = 400.0  # kg/m^3 for objects without a known mass
LINK_CELLS = (2, 2, 2)  # each link collides as the hulls of a 2 x 2 x 2 grid of its pieces
URDF_VERSION = 4  # bumped when the exported URDF changes
PIECES_VERSION = 4  # bumped when fitted_pieces changes (the cache key of an object's pieces)
CONVEX_VOLUME_RATIO = 0.99  # a mesh this close to its hull collides as the hull (collision_pieces)
DROP_CHECK_S = 0.1  # how often a gravity test looks whether the object has dropped (or is at rest)
REST_LOOKS = 2  # stop_at_rest: looks in a row at rest that end a gravity test
HULL_TOLERANCE_M = 1e-3  # how far a collision piece's thinned hull may fall inside its full hull
DIRECTIONS = GRAVITY_DIRECTIONS
CONTROLLERS = ("impedance", "position")


def check_controller(name: str, setting: str) -> None:
    """A clear error for a finger controller that does not exist (``setting`` names the input)."""
    if name not in CONTROLLERS:
        raise NgDataError(f"{setting}={name!r}: not a finger controller; use one of {', '.join(CONTROLLERS)}")


ENGINES = ("mujoco", "pybullet")
TESTS = ("gravity", "force")


def check_engine(settings, group: str) -> None:
    """Clear errors for an engine or a test that does not exist, or MuJoCo settings that cannot work."""
    if settings.engine not in ENGINES:
        raise NgDataError(f"{group}.engine={settings.engine!r}: not a physics engine; use one of {', '.join(ENGINES)}")
    test = getattr(settings, "test", "gravity")
    if test not in TESTS:
        raise NgDataError(f"{group}.test={test!r}: not a physics test; use one of {', '.join(TESTS)}")
    if test == "force" and settings.engine != "mujoco":
        raise NgDataError(f"{group}.test=force: the external-force test runs on physics.engine=mujoco only")
    if not (np.isfinite(getattr(settings, "force_n", 0.0)) and getattr(settings, "force_n", 0.0) >= 0):
        raise NgDataError(f"{group}.force_n={settings.force_n}: must be a force >= 0 in newtons (0: the weight)")
    if settings.engine == "mujoco":
        from ngdata.mujoco_sim import check_mujoco_settings

        check_mujoco_settings(settings, group)


def grasp_simulator(obj, hand, settings: PhysicsSettings | None = None):
    """The physics check's simulator for ``settings.engine``: :class:`GraspSimulator` (PyBullet) or
    :class:`ngdata.mujoco_sim.MujocoGraspSimulator`; both have ``seat``, ``check``,
    ``seat_and_check``, ``held_grasp`` and ``squeezed``."""
    settings = settings or PhysicsSettings()
    if settings.engine == "mujoco":
        from ngdata.mujoco_sim import MujocoGraspSimulator

        return MujocoGraspSimulator(obj, hand, settings)
    return GraspSimulator(obj, hand, settings)


def check_breaking(value: float, setting: str) -> None:
    """A clear error unless ``value`` is a contact breaking threshold Bullet can use (metres > 0)."""
    if not (np.isfinite(value) and value > 0):
        raise NgDataError(f"{setting}={value}: must be a distance > 0 in metres (Bullet's default is 0.02)")


def check_object_pieces(settings, group: str) -> None:
    """A clear error for an object fit that is not a distance >= 0 or a piece cap below 1."""
    fit = settings.object_fit_m
    if not (isinstance(fit, int | float) and np.isfinite(fit) and 0 <= fit < 0.05):
        raise NgDataError(f"{group}.object_fit_m={fit!r}: must be a distance in metres in [0, 0.05) "
                          "(0: the grid of object_cells)")
    if not (isinstance(settings.object_max_pieces, int) and settings.object_max_pieces >= 1):
        raise NgDataError(f"{group}.object_max_pieces={settings.object_max_pieces!r}: must be a whole number >= 1")


def import_pybullet():
    """The pybullet module, or a clear error naming the extra that installs it."""
    try:
        import pybullet
    except ImportError as exc:
        raise NgDataError("physics.engine=pybullet: PyBullet is not installed; "
                          "pip install 'neuralgrasps[pybullet]', or use physics.engine=mujoco") from exc
    return pybullet


def set_contact_breaking(pb, cid: int, value_m: float) -> None:
    """Bullet's contact breaking threshold for the worlds of this process. It is one global value
    in Bullet, read as contact manifolds form, so every simulator sets its own before it steps."""
    pb.setPhysicsEngineParameter(contactBreakingThreshold=float(value_m), physicsClientId=cid)


@dataclass
class PhysicsSettings:
    """Settings of the physics check (``physics.*`` in the sample and build apps).

    ``engine`` picks the simulator (:func:`grasp_simulator`); the ``mujoco_*`` settings are MuJoCo's
    alone, and ``solver_*``, ``collision_margin_m``, ``friction_anchor`` and ``contact_breaking_m``
    Bullet's alone.
    """

    enabled: bool = True
    engine: str = "mujoco"  # mujoco | pybullet (ngdata.mujoco_sim, or this module; docs/grasps.md "Engines")
    test: str = "gravity"  # gravity: gravity from six directions; force: an external force on the
    # object from six directions with gravity off (DexGraspBench's test; MuJoCo only)
    force_n: float = 0.0  # test=force: the force's magnitude in newtons (0: the object's weight)
    mujoco_timestep_s: float = 0.002  # MuJoCo's default step
    mujoco_solref_s: float = 0.005  # MuJoCo contact (and coupling) time constant, >= 2 steps
    mujoco_impratio: float = 10.0  # frictional to normal constraint impedance (elliptic cones)
    mujoco_noslip_iterations: int = 10  # MuJoCo's no-slip post-solver: static friction without the creep of soft contacts (as Bullet's friction anchors)
    mujoco_slide_kp_n_per_m: float = 1e4  # prismatic finger servo stiffness (capped at max_force_n)
    mujoco_slide_armature_kg: float = 0.05  # prismatic finger armature (servo stability)
    duration_s: float = 1.0  # per gravity direction
    settle_s: float = 0.5
    ramp_fraction: float = 0.6  # share of the settle over which the squeeze ramps up
    timestep_s: float = 1.0 / 240.0
    solver_iterations: int = 50  # Bullet's contact solver iterations per step at most (PyBullet's default)
    solver_residual: float = 1e-7  # ... fewer once the solver's residual is below this (PyBullet's default)
    gravity: float = 9.81
    max_displacement_m: float = 0.02
    friction: float = 0.8  # Coulomb friction (Bullet multiplies the two bodies' values: both get sqrt)
    spinning_friction: float = 0.004  # torsional friction, metres (torque / normal force): friction
    # x a 5 mm soft-contact radius, as in the sampler's quality measure
    squeeze_rad: float = 0.25  # controller=position: revolute targets beyond the grasp along the synergy
    squeeze_m: float = 0.01  # prismatic targets beyond the grasp
    max_torque_nm: float = 3.0
    max_force_n: float = 60.0
    controller: str = "impedance"  # revolute joints: "impedance" (torque control) or "position" (motors)
    stiffness_nm_per_rad: float = 20.0  # impedance: K
    damping_nms_per_rad: float = 0.1  # impedance: D
    preload_nm: float = 2.5  # impedance: the seated grip's torque per joint (q_ref = grasp + preload / K)
    link_inertia_kgm2: float = 1e-3  # impedance: hand links' inertia, for a stable explicit stiffness
    object_fit_m: float = 0.0  # > 0: the object collides as convex pieces fitted to this (99 % of its
    # surface within it: ngdata.watertight.fitted_pieces, at most object_max_pieces); 0: the grid of
    # object_cells. 1e-3 fits as closely or more so with 3-8 pieces, but measured, not adopted (docs/results.md)
    object_max_pieces: int = 8
    object_cells: list[int] = field(default_factory=lambda: [3, 3, 3])  # object_fit_m=0: grid cuts
    stop_at_drop: bool = True  # end a grasp's check at its first drop (2 cm): the rest is NaN
    stop_at_rest: bool = True  # end a gravity test once the object is at rest (REST_LOOKS looks)
    rest_speed_m_s: float = 1e-3  # at rest: the object's speed below this ...
    rest_spin_rad_s: float = 0.02  # ... and its angular speed below this
    collision_margin_m: float = 0.0002  # Bullet's default convex margin (mm) would make the
    # grasp's sub-millimetre clearances read as penetrations and eject the object
    friction_anchor: bool = True  # Bullet's friction anchors on hand and object: a contact under static
    # friction stays where it started instead of drifting, so a held object stops creeping and its tests
    # come to rest sooner (false: Bullet's default, data versions <= 13; docs/results.md)
    contact_breaking_m: float = 0.02  # Bullet's contact breaking threshold (its default): it pads the
    # broadphase's bounding boxes and sets when contact points merge and break. 2-5 mm made the checks
    # 1.2-1.35x faster, but resting contacts then pop (a stop at rest no longer keeps every verdict);
    # 1 cm keeps them, for 1.11x; measured, not adopted (docs/results.md)

    def __post_init__(self):
        check_controller(self.controller, "physics.controller")
        if not (isinstance(self.solver_iterations, int) and self.solver_iterations >= 1):
            raise NgDataError(f"physics.solver_iterations={self.solver_iterations!r}: must be a whole number >= 1")
        if not (np.isfinite(self.solver_residual) and self.solver_residual > 0):
            raise NgDataError(f"physics.solver_residual={self.solver_residual}: must be a number > 0")
        check_breaking(self.contact_breaking_m, "physics.contact_breaking_m")
        check_object_pieces(self, "physics")
        check_engine(self, "physics")
        for name in ("rest_speed_m_s", "rest_spin_rad_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise NgDataError(f"physics.{name}={value}: must be a speed > 0 (physics.stop_at_rest=false "
                                  "runs every gravity test in full)")


def object_mass(obj) -> float:
    yid = obj.source.split(":", 1)[1] if obj.source.startswith("ycb:") else None
    return YCB_MASS_KG.get(yid, DEFAULT_DENSITY * float(obj.mesh.volume))


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw of a rotation matrix."""
    pitch = np.arcsin(-np.clip(R[2, 0], -1, 1))
    if abs(np.cos(pitch)) > 1e-9:
        roll, yaw = np.arctan2(R[2, 1], R[2, 2]), np.arctan2(R[1, 0], R[0, 0])
    else:
        roll, yaw = np.arctan2(-R[1, 2], R[1, 1]), 0.0
    return float(roll), float(pitch), float(yaw)


def hand_urdf(hand, folder: Path) -> Path:
    """Write the hand's tree and watertight link meshes as a URDF in ``folder`` (idempotent)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{hand.name}.urdf"
    if path.exists():
        return path
    parts = [f'<robot name="{hand.name}">']
    for name in hand.tree.link_names:
        safe = name.replace(":", "_")
        parts.append(f'<link name="{safe}"><inertial><mass value="0.05"/>'
                     '<inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>')
        if name in hand.link_meshes:
            mesh_file = folder / f"{safe}.obj"
            hand.link_meshes[name].export(mesh_file)
            pieces_file = folder / f"{safe}_collision.obj"
            write_pieces_obj(collision_pieces(hand.link_meshes[name], LINK_CELLS), pieces_file)
            parts.append(f'<visual><geometry><mesh filename="{mesh_file.name}"/></geometry></visual>'
                         f'<collision><geometry><mesh filename="{pieces_file.name}"/></geometry></collision>')
        parts.append("</link>")
    for j in hand.tree.joints:
        xyz = " ".join(f"{v:.9g}" for v in j.origin[:3, 3])
        rpy = " ".join(f"{v:.9g}" for v in _rpy(j.origin[:3, :3]))
        kind = "fixed" if j.kind == "fixed" else j.kind
        lo, hi = (j.lower, j.upper)
        if j.mimic is not None:  # PyBullet ignores mimic tags: the joint is driven to its value
            master = hand.tree.dof_joints[hand.tree.dof_names.index(j.mimic[0])]
            lo, hi = sorted((j.mimic[1] * master.lower + j.mimic[2], j.mimic[1] * master.upper + j.mimic[2]))
        parts.append(
            f'<joint name="{j.name.replace(":", "_")}" type="{kind}"><parent link="{j.parent.replace(":", "_")}"/>'
            f'<child link="{j.child.replace(":", "_")}"/><origin xyz="{xyz}" rpy="{rpy}"/>'
            f'<axis xyz="{" ".join(f"{v:.9g}" for v in j.axis)}"/>'
            f'<limit lower="{lo}" upper="{hi}" effort="100" velocity="10"/></joint>')
    parts.append("</robot>")
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".urdf.partial")
    with os.fdopen(fd, "w") as f:
        f.write("\n".join(parts))
    os.replace(tmp, path)
    return path


def collision_pieces(mesh, cells, fit_m: float = 0.0, max_pieces: int = 8) -> list:
    """The convex pieces a body collides as: ``convex_pieces`` of the mesh on a grid of ``cells``, or
    with ``fit_m`` > 0 ``fitted_pieces`` to ``fit_m`` (at most ``max_pieces``; cached in the user cache,
    keyed by the mesh, the fit and the geometry libraries' versions; the YCB objects' take 2-12 s);
    each hull thinned to within ``HULL_TOLERANCE_M`` (see the module docstring). A convex mesh (volume
    at least ``CONVEX_VOLUME_RATIO`` x its hull's) is its own single piece: cutting it changes no
    surface, only multiplies the shapes Bullet tests (the human hand's fifteen finger segments: the
    checks took 1.7x as long)."""
    with np.errstate(invalid="ignore", divide="ignore"):  # a flat piece's centre of mass is 0 / 0
        if mesh.volume >= CONVEX_VOLUME_RATIO * mesh.convex_hull.volume:
            pieces = [mesh.convex_hull]
        elif fit_m > 0:
            pieces = _cached_fitted_pieces(mesh, float(fit_m), int(max_pieces))
        else:
            pieces = convex_pieces(mesh, cells)
        pieces = [simplify_hull(p, HULL_TOLERANCE_M) for p in pieces] if HULL_TOLERANCE_M > 0 else pieces
    return [p for p in pieces if _has_volume(p)] or pieces


def _has_volume(piece, rel: float = 1e-6) -> bool:
    """A piece that is not flat: its vertices span three dimensions (the smallest singular value of
    the centred vertices above ``rel`` x the largest). A flat piece (cut where the surface is a
    sheet: a thin part of the banana) has no volume to collide with, and MuJoCo refuses its hull."""
    v = np.asarray(piece.vertices, float)
    if len(v) < 4:
        return False
    sv = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)
    return bool(sv[-1] > rel * sv[0])


def object_pieces(mesh, settings) -> list:
    """The convex pieces the object collides as (object frame, metres): :func:`collision_pieces` with
    the settings' ``object_cells``, ``object_fit_m`` and ``object_max_pieces``."""
    return collision_pieces(mesh, settings.object_cells, settings.object_fit_m, settings.object_max_pieces)


def _cached_fitted_pieces(mesh, tol_m: float, max_pieces: int) -> list:
    import trimesh

    from ngdata.assets import atomic_savez, mesh_cache_file
    from ngdata.hands.specs import libraries_tag

    # cut with manifold3d and sampled with trimesh: their versions are part of the key
    path = mesh_cache_file("pieces", mesh.vertices, mesh.faces,
                           f"{tol_m!r}/{max_pieces}/v{PIECES_VERSION}/{libraries_tag()}", ".npz")
    if path.exists():
        try:
            with np.load(path) as z:
                v, f, nv, nf = z["vertices"], z["faces"], z["n_vertices"], z["n_faces"]
            vs, fs = np.split(v, np.cumsum(nv)[:-1]), np.split(f, np.cumsum(nf)[:-1])
            return [trimesh.Trimesh(a, b, process=False) for a, b in zip(vs, fs, strict=True)]
        except (OSError, ValueError, KeyError) as exc:
            log.warning("%s: unreadable cached collision pieces (%s), recomputing", path, exc)
    t = time.perf_counter()
    pieces = fitted_pieces(mesh, tol_m, max_pieces=max_pieces)
    log.info("object collision: %d convex pieces fitted to %.1f mm in %.1f s", len(pieces), 1e3 * tol_m,
             time.perf_counter() - t)
    atomic_savez(path, vertices=np.concatenate([p.vertices for p in pieces]),
                 faces=np.concatenate([p.faces for p in pieces]),
                 n_vertices=np.array([len(p.vertices) for p in pieces]), n_faces=np.array([len(p.faces) for p in pieces]))
    return pieces


def write_pieces_obj(pieces, path: Path) -> None:
    """One OBJ with an object per convex piece (PyBullet loads it as a compound of hulls)."""
    lines, base = [], 1
    for i, m in enumerate(pieces):
        lines.append(f"o piece{i}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in m.vertices]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in m.faces]
        base += len(m.vertices)
    path.write_text("\n".join(lines) + "\n")


def _pose7(T: np.ndarray):
    from scipy.spatial.transform import Rotation

    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


def cached_hand_urdf(hand) -> Path:
    """The hand's URDF in the user cache (written once per hand asset, processing version, URDF
    version and geometry libraries' versions: the collision pieces are cut with trimesh)."""
    from ngdata.assets import cache_root
    from ngdata.hands.specs import libraries_tag

    folder = cache_root() / "urdf" / (f"{hand.name}-{hand.provenance['asset']}"
                                      f"-p{hand.provenance['processing_version']}-u{URDF_VERSION}"
                                      f"-{libraries_tag(hand.provenance['geometry_libraries'])}")
    return hand_urdf(hand, folder)


def _contact_dynamics(settings) -> tuple[float, float]:
    """Per-body friction values: Bullet multiplies the two bodies' values, so each gets the root."""
    return float(np.sqrt(settings.friction)), float(np.sqrt(settings.spinning_friction))


def object_body(pb, cid: int, mesh, mass_kg: float, pieces_file: Path, settings, write: bool = True) -> int:
    """A dynamic object body: the mesh as a compound of convex pieces (:func:`object_pieces`, written
    to ``pieces_file``; ``write=False`` reuses that file), with the settings' friction and collision
    margin."""
    if write:
        write_pieces_obj(object_pieces(mesh, settings), pieces_file)
    mu, spin = _contact_dynamics(settings)
    col = pb.createCollisionShape(pb.GEOM_MESH, fileName=str(pieces_file), physicsClientId=cid)
    body = pb.createMultiBody(baseMass=float(mass_kg), baseCollisionShapeIndex=col, basePosition=[0, 0, 0],
                              physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=mu, spinningFriction=spin,
                      collisionMargin=settings.collision_margin_m, frictionAnchor=int(settings.friction_anchor),
                      physicsClientId=cid)
    return body


def hand_body(pb, cid: int, urdf: Path, settings, fixed_base: bool) -> tuple[int, dict[str, tuple[int, int]]]:
    """Load a hand URDF with the settings' friction and margin; returns (body, joint name -> (index, type))."""
    mu, spin = _contact_dynamics(settings)
    anchor = int(settings.friction_anchor)
    body = pb.loadURDF(str(urdf), useFixedBase=fixed_base, physicsClientId=cid)
    joints = {}
    for i in range(pb.getNumJoints(body, physicsClientId=cid)):
        info = pb.getJointInfo(body, i, physicsClientId=cid)
        joints[info[1].decode()] = (i, info[2])
        pb.changeDynamics(body, i, lateralFriction=mu, spinningFriction=spin,
                          collisionMargin=settings.collision_margin_m, frictionAnchor=anchor, physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=mu, collisionMargin=settings.collision_margin_m, frictionAnchor=anchor,
                      physicsClientId=cid)
    return body, joints


class FingerControl:
    """The hand's joint controls in one PyBullet world (the physics check's and the pick test's).

    ``settings`` carries ``controller``, ``stiffness_nm_per_rad``, ``damping_nms_per_rad``,
    ``max_torque_nm``, ``max_force_n`` and ``link_inertia_kgm2``. Prismatic joints (and every joint
    under ``controller="position"``) are Bullet's force-limited position motors; under
    ``"impedance"`` revolute joints are torque controlled, ``tau = K (ref - q) - D qdot`` capped at
    ``max_torque_nm`` (see the module docstring). ``set(q)`` gives new references (hand dof order);
    ``apply()`` must run before every ``stepSimulation``: the torques are recomputed each step.
    """

    def __init__(self, pb, cid: int, body: int, hand, joints: dict[str, tuple[int, int]], settings):
        check_controller(settings.controller, "controller")
        self.pb, self.cid, self.body, self.hand, self.s = pb, cid, body, hand, settings
        self.moving = [j for j in hand.tree.joints if j.kind != "fixed"]
        self.index = [joints[j.name.replace(":", "_")][0] for j in self.moving]
        self.torque = np.array([settings.controller == "impedance" and j.kind != "prismatic" for j in self.moving])
        self.limit = np.array([settings.max_force_n if j.kind == "prismatic" else settings.max_torque_nm
                               for j in self.moving])
        self.t_idx = [i for i, t in zip(self.index, self.torque, strict=True) if t]
        if self.t_idx:  # free these joints of Bullet's default velocity motors: torques alone drive them
            for i in self.t_idx:
                pb.changeDynamics(body, i, localInertiaDiagonal=[settings.link_inertia_kgm2] * 3, physicsClientId=cid)
            pb.setJointMotorControlArray(body, self.t_idx, pb.VELOCITY_CONTROL, forces=[0.0] * len(self.t_idx),
                                         physicsClientId=cid)
        self.ref = np.zeros(int(self.torque.sum()))

    def joint_values(self, q: np.ndarray) -> np.ndarray:
        """Values (J,) of the moving joints (mimic joints included) for dof values ``q``."""
        values = self.hand.tree.joint_values(np.asarray(q, float)[None])
        return np.array([float(values[j.name][0]) for j in self.moving])

    def reset(self, q: np.ndarray) -> None:
        """Teleport the joints to ``q`` (at rest) and make it the reference."""
        for i, v in zip(self.index, self.joint_values(q), strict=True):
            self.pb.resetJointState(self.body, i, v, physicsClientId=self.cid)
        self.set(q)

    def set(self, q: np.ndarray) -> None:
        """New references ``q`` (dof,): motor targets now, torque references from the next ``apply``."""
        v = self.joint_values(q)
        for i, value, limit, t in zip(self.index, v, self.limit, self.torque, strict=True):
            if not t:
                self.pb.setJointMotorControl2(self.body, i, self.pb.POSITION_CONTROL, targetPosition=value,
                                              force=limit, physicsClientId=self.cid)
        self.ref = v[self.torque]

    def apply(self) -> None:
        """This step's impedance torques (nothing under position control)."""
        if not self.t_idx:
            return
        pb, s = self.pb, self.s
        state = pb.getJointStates(self.body, self.t_idx, physicsClientId=self.cid)
        q = np.array([x[0] for x in state])
        qd = np.array([x[1] for x in state])
        lim = self.limit[self.torque]
        tau = np.clip(s.stiffness_nm_per_rad * (self.ref - q) - s.damping_nms_per_rad * qd, -lim, lim)
        pb.setJointMotorControlArray(self.body, self.t_idx, pb.TORQUE_CONTROL, forces=tau.tolist(),
                                     physicsClientId=self.cid)


def squeeze_offsets(hand, settings) -> np.ndarray:
    """(dof,) how far past the grasp each joint's reference goes along the closing synergy: the
    prismatic ``squeeze_m``; revolute ``preload_nm / K`` under impedance, else ``squeeze_rad``."""
    revolute = (settings.preload_nm / settings.stiffness_nm_per_rad if settings.controller == "impedance"
                else settings.squeeze_rad)
    return np.sign(hand.synergy_vector()) * np.array(
        [settings.squeeze_m if j.kind == "prismatic" else revolute for j in hand.tree.dof_joints])


class CheckProtocol:
    """The physics check's protocol over an engine's two phases, shared by both engines'
    simulators: ``_settle(T_base, q, give_up_m)`` (a fresh world and the gravity-free squeeze; sets
    ``last_settle_m`` and returns the object's settled position) and ``_gravity_tests(settled)``."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def squeezed(self, q: np.ndarray) -> np.ndarray:
        """(dof,) the squeeze references of grasp ``q``: ``squeeze_offsets`` past it, within the limits."""
        return np.clip(q + squeeze_offsets(self.hand, self.s), self.hand.lower, self.hand.upper)

    def seat(self, T_base: np.ndarray, q: np.ndarray, give_up_m: float | None = None) -> float:
        """The check's first phase alone: the hand at grasp ``(T_base, q)``, the squeeze ramps up and
        settles for ``settle_s`` without gravity. Returns how far the object moved (metres; also
        ``last_settle_m``). A grip that finds no equilibrium pushes the object out of the hand here.
        With ``give_up_m`` the settle ends as soon as the object is that far from where it started
        and returns that distance (>= ``give_up_m``): the seat test's verdict is decided. Of 192 human
        hand candidates on three objects, one object that got 1 cm away came back within 1 cm by the
        settle's end, and most got there before the squeeze had finished ramping up (docs/results.md).
        """
        self._settle(T_base, q, give_up_m)
        return self.last_settle_m

    def check(self, T_base: np.ndarray, q: np.ndarray) -> tuple[bool, np.ndarray]:
        """(sim_success, displacements (6,) in metres) of one grasp. ``last_rest_s`` (6,) keeps when
        each gravity test ended at rest (NaN: it ran in full, dropped or was not reached)."""
        return self._gravity_tests(self._settle(T_base, q))

    def seat_and_check(self, T_base: np.ndarray, q: np.ndarray, give_up_m: float,
                       stop_m: float | None = None) -> tuple[float, tuple[bool, np.ndarray] | None]:
        """The seat test (``seat(T_base, q, give_up_m)``) and, for a grasp that seats (moved less
        than ``give_up_m``), the check's gravity tests straight on from its settled world: a seated
        grasp's settle ran in full, so this is the state ``check`` would settle to in its own fresh
        world, and the verdict is ``check``'s without settling twice. Returns (seat distance in
        metres, (sim_success, displacements (6,)) or None for a grasp that did not seat);
        ``last_gravity_s`` is the wall time of the gravity tests (0 when they did not run). With
        ``stop_m`` > ``give_up_m`` the settle runs on until the object is ``stop_m`` away, so that
        :meth:`held_grasp` can read where a grasp that moved but stayed in the hand came to."""
        settled = self._settle(T_base, q, max(give_up_m, stop_m or 0.0))
        self.last_gravity_s = 0.0
        if self.last_settle_m >= give_up_m:
            return self.last_settle_m, None
        t = time.perf_counter()
        verdict = self._gravity_tests(settled)
        self.last_gravity_s = time.perf_counter() - t
        return self.last_settle_m, verdict


class GraspSimulator(CheckProtocol):
    """One PyBullet world for one (object, hand) pair; ``check`` tests one grasp at a time."""

    def __init__(self, obj, hand, settings: PhysicsSettings | None = None):
        pb = import_pybullet()

        self.pb, self.obj, self.hand = pb, obj, hand
        self.s = settings or PhysicsSettings()
        # called as look_hook(direction index, seconds into the test, settled object position (3,)) at
        # each of a gravity test's looks (every DROP_CHECK_S), before its drop and rest checks: for
        # traces of the tests (bench/gravity_trace.py)
        self.look_hook = None
        self.cid = pb.connect(pb.DIRECT)
        self.urdf = cached_hand_urdf(hand)
        self._obj_file = Path(tempfile.mkdtemp(prefix="ngdata-obj-")) / "object.obj"
        self._build(write=True)

    def _build(self, write: bool = False) -> None:
        """The world from scratch: object, hand, controls. Every grasp gets a fresh one, as every
        pick does in :class:`ngdata.pick.PickSimulator`: Bullet's broadphase and contact caches keep
        a trace of every contact a world has had, and a grasp's verdict depended on which grasps had
        been checked before it in the same world."""
        pb, cid = self.pb, self.cid
        pb.resetSimulation(physicsClientId=cid)
        pb.setTimeStep(self.s.timestep_s, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSolverIterations=self.s.solver_iterations,
                                     solverResidualThreshold=self.s.solver_residual, physicsClientId=cid)
        set_contact_breaking(pb, cid, self.s.contact_breaking_m)
        self.obj_id = object_body(pb, cid, self.obj.mesh, object_mass(self.obj), self._obj_file, self.s, write=write)
        # no self-collision: neighbouring segments overlap at their joints by construction
        self.hand_id, self._joints = hand_body(pb, cid, self.urdf, self.s, fixed_base=True)
        self.control = FingerControl(pb, cid, self.hand_id, self.hand, self._joints, self.s)
        self._dof_index = [self._joints[j.name.replace(":", "_")][0] for j in self.hand.tree.dof_joints]

    def close(self) -> None:
        self.pb.disconnect(self.cid)
        try:
            os.remove(self._obj_file)
            os.rmdir(self._obj_file.parent)
        except OSError:
            pass

    def held_grasp(self) -> tuple[np.ndarray, np.ndarray]:
        """The grasp as this world holds it now: ``T_base`` (4, 4), the hand's base in the object's
        frame where the object is now, and ``q`` (dof,), the hand's joint values (within its limits).
        After a settle in which the object moved, this is the grasp the squeeze moved it into."""
        pb, cid = self.pb, self.cid
        pos, orn = pb.getBasePositionAndOrientation(self.obj_id, physicsClientId=cid)
        T_world_object = np.eye(4)
        T_world_object[:3, :3] = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        T_world_object[:3, 3] = pos
        q = np.array([s[0] for s in pb.getJointStates(self.hand_id, self._dof_index, physicsClientId=cid)])
        return np.linalg.inv(T_world_object) @ self._T_world_base, np.clip(q, self.hand.lower, self.hand.upper)

    def _settle(self, T_base: np.ndarray, q: np.ndarray, give_up_m: float | None = None) -> np.ndarray:
        """In a fresh world, pose the hand and object and run the gravity-free squeeze; the object's
        settled position (3,) (with ``give_up_m``: its position once it got that far, if it did)."""
        pb, cid = self.pb, self.cid
        q = np.asarray(q, float)
        pos, orn = _pose7(T_base)
        self._build()
        self._T_world_base = np.array(T_base, float)  # the object starts at the world's origin
        pb.resetBasePositionAndOrientation(self.hand_id, pos, orn, physicsClientId=cid)
        pb.resetBasePositionAndOrientation(self.obj_id, [0, 0, 0], [0, 0, 0, 1], physicsClientId=cid)
        pb.resetBaseVelocity(self.obj_id, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        q_squeeze = self.squeezed(q)
        self.control.reset(q)
        pb.setGravity(0, 0, 0, physicsClientId=cid)
        settle = int(round(self.s.settle_s / self.s.timestep_s))
        ramp = max(1, int(round(self.s.ramp_fraction * settle)))
        for step in range(settle):  # the squeeze ramps up, then holds
            if step <= ramp:
                a = step / ramp
                self.control.set((1 - a) * q + a * q_squeeze)
            self.control.apply()
            pb.stepSimulation(physicsClientId=cid)
            if give_up_m is not None:
                now = np.array(pb.getBasePositionAndOrientation(self.obj_id, physicsClientId=cid)[0])
                if np.linalg.norm(now) >= give_up_m:
                    break
        settled = np.array(pb.getBasePositionAndOrientation(self.obj_id, physicsClientId=cid)[0])
        self.last_settle_m = float(np.linalg.norm(settled))
        return settled

    def _gravity_tests(self, settled: np.ndarray) -> tuple[bool, np.ndarray]:
        """The six gravity tests from the world as the settle left it (object at ``settled`` (3,))."""
        pb, cid = self.pb, self.cid
        state = pb.saveState(physicsClientId=cid)
        disp = np.full(len(DIRECTIONS), np.nan)
        steps = int(round(self.s.duration_s / self.s.timestep_s))
        looking = self.s.stop_at_drop or self.s.stop_at_rest
        every = max(1, int(round(DROP_CHECK_S / self.s.timestep_s))) if looking else steps + 1

        def moved() -> float:  # under gravity, from where the squeeze seated it
            now = np.array(pb.getBasePositionAndOrientation(self.obj_id, physicsClientId=cid)[0])
            return float(np.linalg.norm(now - settled))

        def at_rest() -> bool:
            v, w = pb.getBaseVelocity(self.obj_id, physicsClientId=cid)
            return bool(np.linalg.norm(v) < self.s.rest_speed_m_s and np.linalg.norm(w) < self.s.rest_spin_rad_s)

        self.last_rest_s = np.full(len(DIRECTIONS), np.nan)
        for k, d in enumerate(DIRECTIONS):
            pb.restoreState(stateId=state, physicsClientId=cid)
            pb.setGravity(*(self.s.gravity * d), physicsClientId=cid)
            resting = 0
            for step in range(1, steps + 1):
                self.control.apply()
                pb.stepSimulation(physicsClientId=cid)
                if step % every or step == steps:
                    continue
                if self.look_hook is not None:
                    self.look_hook(k, step * self.s.timestep_s, settled)
                if self.s.stop_at_drop and moved() >= self.s.max_displacement_m:
                    break  # moved 2 cm: a drop (the limit holds at every look, not only at the end)
                resting = resting + 1 if self.s.stop_at_rest and at_rest() else 0
                if resting >= REST_LOOKS:
                    self.last_rest_s[k] = step * self.s.timestep_s
                    break  # at rest under this load: it stays where it is
            disp[k] = moved()
            if self.s.stop_at_drop and disp[k] >= self.s.max_displacement_m:
                break  # the verdict is decided; the directions not tested stay NaN
        pb.removeState(state, physicsClientId=cid)
        return bool((disp < self.s.max_displacement_m).all()), disp
