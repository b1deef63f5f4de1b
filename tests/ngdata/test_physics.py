import importlib.util

import numpy as np
import pytest
import trimesh

from ngdata.hands import load_hand
from ngdata.objects import ObjectMesh
from ngdata.physics import GraspSimulator, PhysicsSettings, object_mass
from ngdata.sampler import SamplerSettings, auto_grasp, combine_fingers
from ngdata.sdfgrid import SDFGrid

needs_pybullet = pytest.mark.skipif(importlib.util.find_spec("pybullet") is None,
                                    reason="PyBullet is an optional extra (neuralgrasps[pybullet])")


def _box(extents):
    mesh = trimesh.creation.box(extents=extents)
    return ObjectMesh("box", "test", mesh, np.zeros(3), "m", True, "as-is", {"mean_m": 0.0, "max_m": 0.0})


def _centred_grasp(hand, obj, depth=0.02):
    """Palm above the box, fingers reaching ``depth`` down its sides, closed onto it."""
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces)
    R = np.array([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]])
    tip = hand.pose(np.linalg.inv(hand.T_base_palm), hand.q_open).points[0, :, 2].max()
    T_palm = np.eye(4)
    T_palm[:3, :3], T_palm[:3, 3] = R, [0, 0, obj.mesh.bounds[1, 2] + tip - depth]
    T = (T_palm @ np.linalg.inv(hand.T_base_palm))[None]
    q_f = auto_grasp(grid, hand, T, hand.q_open[None], SamplerSettings())
    q, T = combine_fingers(hand, hand.q_open[None], q_f, T)
    return T[0], q[0]


def _panda_box_grasp():
    """The Panda's centred grasp of a 5 x 3 x 6 cm box: (hand, object, T_base, q)."""
    hand = load_hand("panda")
    obj = _box([0.05, 0.03, 0.06])
    return (hand, obj, *_centred_grasp(hand, obj))


@needs_pybullet
def test_a_good_grasp_holds_and_an_open_gripper_drops():
    hand, obj, T, q = _panda_box_grasp()
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:
        held, disp = sim.check(T, q)
        assert held and disp.max() < 0.02 and disp.shape == (6,)
        dropped, disp_open = sim.check(T, hand.q_open)  # the same pose with the fingers wide open
        # the check ends at the first drop: that direction moved >= 2 cm, the untested ones are NaN
        tested = ~np.isnan(disp_open)
        assert not dropped and disp_open[tested][-1] >= 0.02 and tested.sum() < 6
    with GraspSimulator(obj, hand, PhysicsSettings(stop_at_drop=False, stop_at_rest=False)) as sim:
        full_held, full = sim.check(T, q)
        full_dropped, full_open = sim.check(T, hand.q_open)
    assert full_held and not full_dropped  # the same verdicts, all six directions run in full
    assert np.isfinite(full_open).all() and full_open.max() > 0.05
    assert np.allclose(full, disp, atol=1e-3)  # a held grasp rests where the full second leaves it


@needs_pybullet
def test_a_test_ends_once_the_object_is_at_rest_with_the_verdict_of_the_full_second():
    hand, obj, T, q = _panda_box_grasp()
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:
        held, disp = sim.check(T, q)
        rest = sim.last_rest_s.copy()
        dropped, _ = sim.check(T, hand.q_open)
        assert np.isnan(sim.last_rest_s).all()  # a falling object is never at rest
    with GraspSimulator(obj, hand, PhysicsSettings(stop_at_rest=False)) as sim:
        looks = []
        sim.look_hook = lambda k, t, settled: looks.append((k, t, np.linalg.norm(
            np.array(sim.pb.getBasePositionAndOrientation(sim.obj_id, physicsClientId=sim.cid)[0]) - settled)))
        full_held, full = sim.check(T, q)
        assert np.isnan(sim.last_rest_s).all()
    # the hook saw every look of the six full tests (0.1 ... 0.9 s) and the displacement they measure
    assert [(k, round(t, 6)) for k, t, _ in looks] == [(k, round(0.1 * i, 6)) for k in range(6) for i in range(1, 10)]
    assert abs(looks[-1][2] - full[5]) < 1e-3
    assert held and full_held and not dropped
    ended = rest[np.isfinite(rest)]  # the grip that creeps (a few mm/s here) is not at rest: its tests run on
    assert len(ended) >= 1 and (ended >= 0.2 - 1e-9).all() and (ended < 1.0).all()
    assert np.abs(full - disp).max() < 1e-3  # where it rested is where the full second leaves it


@needs_pybullet
def test_a_verdict_does_not_depend_on_the_grasps_checked_before_it():
    hand, obj, T, q = _panda_box_grasp()
    shifted = T.copy()
    shifted[:3, 3] += [0.0, 0.004, -0.003]  # another grasp, with contacts of its own
    with GraspSimulator(obj, hand, PhysicsSettings(stop_at_rest=False)) as sim:
        first = sim.check(T, q)
        again = sim.check(T, q)  # in one world, contact caches made these differ by 0.1 mm
        sim.check(shifted, q)
        sim.check(T, hand.q_open)
        last = sim.check(T, q)
    for other in (again, last):  # bit for bit: each grasp in a fresh world
        assert other[0] == first[0] and np.array_equal(other[1], first[1])


def test_physics_settings_are_checked():
    from ngdata.errors import NgDataError

    with pytest.raises(NgDataError, match="rest_speed_m_s"):
        PhysicsSettings(rest_speed_m_s=0.0)
    with pytest.raises(NgDataError, match="rest_spin_rad_s"):
        PhysicsSettings(rest_spin_rad_s=float("nan"))
    with pytest.raises(NgDataError, match="solver_iterations"):
        PhysicsSettings(solver_iterations=0)
    with pytest.raises(NgDataError, match="solver_residual"):
        PhysicsSettings(solver_residual=-1.0)
    with pytest.raises(NgDataError, match="physics.contact_breaking_m"):
        PhysicsSettings(contact_breaking_m=0.0)
    from ngdata.pick import PickSettings

    with pytest.raises(NgDataError, match="pick.contact_breaking_m"):
        PickSettings(contact_breaking_m=float("inf"))


@needs_pybullet
def test_the_contact_breaking_threshold_decides_which_near_pairs_keep_contact_points():
    """Two convex boxes touch, then 1 mm apart: at Bullet's default threshold (2 cm) the pair keeps
    contact points at a positive distance; at 5 mm it keeps none; each simulator sets its own value
    whatever another one set before (the value is global in Bullet)."""
    import pybullet as pb

    from ngdata.physics import set_contact_breaking

    cid = pb.connect(pb.DIRECT)
    try:
        corners = trimesh.creation.box(extents=[0.04] * 3).vertices.tolist()
        shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=corners, physicsClientId=cid)
        pb.setGravity(0, 0, 0, physicsClientId=cid)

        def kept_at(threshold_m: float) -> list[float]:
            set_contact_breaking(pb, cid, threshold_m)
            a = pb.createMultiBody(0, shape, basePosition=[0, 0, 0], physicsClientId=cid)
            b = pb.createMultiBody(0.1, shape, basePosition=[0.0399, 0, 0], physicsClientId=cid)  # touching
            for body in (a, b):
                pb.changeDynamics(body, -1, collisionMargin=0.0002, physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            pb.resetBasePositionAndOrientation(b, [0.041, 0, 0], [0, 0, 0, 1], physicsClientId=cid)  # 1 mm gap
            pb.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            out = [c[8] for c in pb.getContactPoints(a, b, physicsClientId=cid)]
            pb.removeBody(b, physicsClientId=cid)
            pb.removeBody(a, physicsClientId=cid)
            return out

        near = kept_at(0.02)
        assert near and all(d > 0 for d in near)  # speculative points across the gap
        assert kept_at(0.005) == []
        assert kept_at(0.02) == near
    finally:
        pb.disconnect(cid)


def test_object_masses():
    from ngdata.objects import load_object

    assert abs(object_mass(load_object("cracker_box")) - 0.411) < 1e-9
    assert abs(object_mass(_box([0.1, 0.1, 0.1])) - 0.4) < 1e-9  # 400 kg/m^3 by default


@needs_pybullet
def test_impedance_fingers_hold_a_barrett_grasp_and_settle_at_their_reference():
    hand = load_hand("barrett")
    obj = _box([0.06, 0.04, 0.1])
    T, q = _centred_grasp(hand, obj, depth=0.04)
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:  # impedance by default
        held, disp = sim.check(T, q)
        assert held and disp.max() < 0.002  # stiff fingers: under a millimetre of give per direction
        far = T.copy()
        far[:3, 3] += [1.0, 0.0, 0.0]  # nothing to touch: each joint comes to rest at its reference
        assert not sim.check(far, q)[0]
        c = sim.control
        ref = c.joint_values(sim.squeezed(q))[c.torque]
        grasp = c.joint_values(q)[c.torque]
        now = np.array([s[0] for s in sim.pb.getJointStates(sim.hand_id, c.t_idx, physicsClientId=sim.cid)])
    s = PhysicsSettings()
    assert c.torque.all()  # the Barrett's joints are all revolute: all torque controlled
    moved = np.abs(ref - grasp) > 1e-9  # joints at a limit keep their grasp value
    assert moved.any() and np.allclose(np.abs(ref - grasp)[moved], s.preload_nm / s.stiffness_nm_per_rad)
    assert np.abs(now - ref).max() < 0.01  # the spring's rest point, not a motor pushing past it


@needs_pybullet
def test_friction_anchors_stop_a_held_object_creeping():
    hand = load_hand("barrett")
    obj = _box([0.05, 0.03, 0.06])
    T, q = _centred_grasp(hand, obj)
    results = {}
    for anchor in (False, True):
        with GraspSimulator(obj, hand, PhysicsSettings(friction_anchor=anchor)) as sim:
            held, disp = sim.check(T, q)
            results[anchor] = (held, disp, sim.last_rest_s.copy())
    (held_off, disp_off, rest_off), (held_on, disp_on, rest_on) = results[False], results[True]
    assert held_off and held_on
    # without anchors the contacts drift under the load: the box creeps a millimetre or more per test and
    # no test comes to rest; anchored, it stays within a fraction of a millimetre and every test rests early
    assert disp_off.min() > 1e-3 and np.isnan(rest_off).all()
    assert disp_on.max() < 3e-4 and np.isfinite(rest_on).all() and rest_on.max() < 0.5

def test_unknown_controller_is_a_clear_error():
    import pytest

    from ngdata.errors import NgDataError
    from ngdata.pick import PickSettings

    with pytest.raises(NgDataError, match="physics.controller='pid'.*impedance, position"):
        PhysicsSettings(controller="pid")
    with pytest.raises(NgDataError, match="pick.controller"):
        PickSettings(controller="torque")


def test_a_convex_link_collides_as_one_hull_and_a_concave_one_as_pieces():
    from ngdata.physics import LINK_CELLS, collision_pieces

    box = trimesh.creation.box([0.02, 0.03, 0.04])
    pieces = collision_pieces(box, LINK_CELLS)
    assert len(pieces) == 1 and pieces[0].volume == pytest.approx(box.volume, rel=1e-6)
    ell = trimesh.boolean.union([trimesh.creation.box([0.06, 0.02, 0.02]),
                                 trimesh.creation.box([0.02, 0.06, 0.02], transform=trimesh.transformations.
                                                      translation_matrix([-0.02, 0.02, 0]))])
    pieces = collision_pieces(ell, LINK_CELLS)
    assert len(pieces) > 1  # an L's hull would fill its inner corner
    assert sum(p.volume for p in pieces) < 0.9 * ell.convex_hull.volume


def test_an_object_collides_as_pieces_fitted_to_its_surface_and_they_are_cached(tmp_path, monkeypatch):
    from ngdata.errors import NgDataError
    from ngdata.physics import collision_pieces, object_pieces
    from ngdata.pick import PickSettings
    from ngdata.watertight import hull_depths

    monkeypatch.setenv("NGDATA_CACHE", str(tmp_path))
    ell = trimesh.boolean.union([trimesh.creation.box([0.12, 0.04, 0.04]),
                                 trimesh.creation.box([0.04, 0.12, 0.04], transform=trimesh.transformations.
                                                      translation_matrix([-0.04, 0.04, 0]))])
    surface, _ = trimesh.sample.sample_surface(ell, 2000, seed=3)
    fitted = object_pieces(ell, PhysicsSettings(object_fit_m=1e-3))
    grid = object_pieces(ell, PhysicsSettings())  # the default: a 3 x 3 x 3 grid
    assert [len(p.vertices) for p in grid] == [len(p.vertices) for p in collision_pieces(ell, [3, 3, 3])]
    assert len(grid) >= 9 and len(fitted) < len(grid)

    def bulge(pieces):  # depth of the surface inside the compound (m)
        return np.quantile(np.stack([hull_depths(h, surface) for h in pieces]).max(0), 0.99)

    # 99 % of the fit's own surface samples within 1 mm; on other samples, about that
    assert bulge(fitted) < 2e-3 and bulge(fitted) < 0.5 * bulge([ell.convex_hull])
    (cached,) = (tmp_path / "pieces").glob("*.npz")
    again = object_pieces(ell, PhysicsSettings(object_fit_m=1e-3))  # read back from the cache
    np.testing.assert_array_equal(np.concatenate([p.vertices for p in again]),
                                  np.concatenate([p.vertices for p in fitted]))
    cached.write_bytes(b"not an npz")  # a damaged cache entry is recomputed, not trusted
    np.testing.assert_array_equal(np.concatenate([p.vertices for p in object_pieces(ell, PhysicsSettings(object_fit_m=1e-3))]),
                                  np.concatenate([p.vertices for p in fitted]))
    with pytest.raises(NgDataError, match="physics.object_fit_m"):
        PhysicsSettings(object_fit_m=-0.001)
    with pytest.raises(NgDataError, match="pick.object_max_pieces"):
        PickSettings(object_max_pieces=0)


@needs_pybullet
def test_seat_is_the_checks_gravity_free_first_phase():
    hand = load_hand("barrett")
    obj = _box([0.06, 0.04, 0.1])
    T, q = _centred_grasp(hand, obj, depth=0.04)
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:
        seat = sim.seat(T, q)
        # a limit the object never reaches changes nothing; one it passes ends the settle right there
        assert sim.seat(T, q, give_up_m=0.05) == seat
        early = sim.seat(T, q, give_up_m=0.002)
        assert 0.002 <= early < seat
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:  # a fresh world: the same steps
        held, _ = sim.check(T, q)
        assert sim.last_settle_m == pytest.approx(seat, abs=1e-9)
    assert held and 0 < seat < 0.015  # the squeeze seats the box about 1 cm into the grip, and it holds


@needs_pybullet
def test_a_seated_grasp_goes_on_to_the_checks_verdict_from_the_seat_tests_world():
    hand = load_hand("barrett")
    obj = _box([0.06, 0.04, 0.1])
    T, q = _centred_grasp(hand, obj, depth=0.04)
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:
        held, disp = sim.check(T, q)
        settle = sim.last_settle_m
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:
        seat, verdict = sim.seat_and_check(T, q, give_up_m=0.05)
        assert seat == settle and sim.last_gravity_s > 0
        assert verdict[0] == held and np.array_equal(verdict[1], disp, equal_nan=True)  # bit for bit
        # a limit the squeeze passes: the seat test fails there and no gravity test runs
        seat, verdict = sim.seat_and_check(T, q, give_up_m=0.002)
        assert verdict is None and seat >= 0.002 and sim.last_gravity_s == 0


@needs_pybullet
def test_held_grasp_is_the_hand_in_the_frame_of_the_object_where_it_now_is():
    from scipy.spatial.transform import Rotation

    hand, obj, T, q = _panda_box_grasp()
    with GraspSimulator(obj, hand, PhysicsSettings()) as sim:
        sim.seat(T, q)
        pb, cid = sim.pb, sim.cid
        # move the object and the fingers somewhere known, as a settle that moved them would
        R = Rotation.from_euler("xyz", [0.3, -0.2, 0.5])
        T_world_object = np.eye(4)
        T_world_object[:3, :3], T_world_object[:3, 3] = R.as_matrix(), [0.01, -0.02, 0.015]
        pb.resetBasePositionAndOrientation(sim.obj_id, T_world_object[:3, 3].tolist(), R.as_quat().tolist(),
                                           physicsClientId=cid)
        q_new = np.clip(q - 0.004, hand.lower, hand.upper)
        sim.control.reset(q_new)  # both Panda fingers (one dof, a mimic joint)
        T_held, q_held = sim.held_grasp()
    np.testing.assert_allclose(T_held, np.linalg.inv(T_world_object) @ T, atol=1e-6)
    np.testing.assert_allclose(q_held, q_new, atol=1e-9)
    assert q_held.shape == (hand.dof,)


def test_flat_collision_pieces_are_dropped():
    """A piece cut where the surface is a sheet (the banana's tip) has no volume: MuJoCo refuses its
    hull, so the pieces a body collides as leave it out."""
    import trimesh

    from ngdata.physics import _has_volume

    flat = trimesh.Trimesh([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0.02, 0.02, 0]], [[0, 1, 2], [1, 3, 2]],
                           process=False)
    assert not _has_volume(flat)
    assert _has_volume(trimesh.creation.box((0.02, 0.02, 0.0001)))
