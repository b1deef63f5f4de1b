"""The MuJoCo engine: its model matches the hand's kinematics, couplings hold, the check's protocol
and interface are PyBullet's, and bad settings are clear errors."""

import numpy as np
import pytest
import trimesh

from ngdata.errors import NgDataError
from ngdata.hands import load_hand
from ngdata.objects import ObjectMesh
from ngdata.physics import PhysicsSettings, grasp_simulator
from ngdata.pick import PickSettings, pick_simulator
from tests.ngdata.test_physics import _box, _centred_grasp, _panda_box_grasp

mujoco = pytest.importorskip("mujoco")

from ngdata.mujoco_sim import (  # noqa: E402
    MujocoGraspSimulator,
    coupling_weights,
    hand_spec,
    rotation_of,
)

MJ = PhysicsSettings(engine="mujoco")


@pytest.mark.parametrize("name", ["fetch", "panda", "barrett", "allegro", "human"])
def test_the_model_moves_every_link_as_the_hands_forward_kinematics(name):
    hand = load_hand(name)
    spec, _, names = hand_spec(hand, MJ)
    model = spec.compile()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    q = hand.lower + rng.uniform(size=hand.dof) * (hand.upper - hand.lower)
    values = hand.tree.joint_values(q[None])
    for j in hand.tree.joints:
        if j.kind != "fixed":
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, names[j.name])
            data.qpos[model.jnt_qposadr[jid]] = values[j.name][0]
    mujoco.mj_kinematics(model, data)
    T = hand.tree.link_transforms(q[None])[0]
    for i, link in enumerate(hand.tree.link_names):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"hand_{link}".replace(":", "_"))
        np.testing.assert_allclose(data.xpos[b], T[i][:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.xmat[b].reshape(3, 3), T[i][:3, :3], atol=1e-9)
    # one actuator per free joint, one joint equality per coupled joint; limits in radians / metres
    n_mimic = sum(j.kind != "fixed" and j.mimic is not None for j in hand.tree.joints)
    assert model.nu == hand.dof and model.neq == n_mimic
    for j in hand.tree.dof_joints:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, names[j.name])
        np.testing.assert_allclose(model.jnt_range[jid], [j.lower, j.upper], atol=1e-12)


def test_coupled_joints_follow_their_master_under_the_squeeze():
    """The Barrett's distal joints are equalities of their proximal ones: after a free squeeze in
    the air (nothing to touch) every coupled joint sits at its coupled value."""
    hand = load_hand("barrett")
    obj = _box([0.06, 0.04, 0.1])
    T, q = _centred_grasp(hand, obj, depth=0.04)
    far = T.copy()
    far[:3, 3] += [1.0, 0.0, 0.0]
    with MujocoGraspSimulator(obj, hand, MJ) as sim:
        sim.seat(far, q)
        qq = sim.control.q()
        values = hand.tree.joint_values(qq[None])
        for j, adr in zip(sim.control.moving, sim.control.qadr, strict=True):
            assert abs(sim.data.qpos[adr] - values[j.name][0]) < 2e-3, j.name
        # each free joint came to rest at its squeeze reference (nothing resists it)
        np.testing.assert_allclose(qq, sim.squeezed(q), atol=5e-3)


def test_coupling_weights_give_a_coupled_finger_the_pybullet_squeeze():
    panda = load_hand("panda")  # finger 2 mimics finger 1 with multiplier 1: twice the gain and cap
    squares, sums = coupling_weights(panda)
    assert squares == {"panda_finger_joint1": 2.0} and sums == {"panda_finger_joint1": 2.0}
    fetch_squares, _ = coupling_weights(load_hand("fetch"))
    assert list(fetch_squares.values()) == [2.0]
    allegro = coupling_weights(load_hand("allegro"))[0]
    assert set(allegro.values()) == {1.0}  # no couplings: one controller per joint, as in PyBullet


def test_a_good_grasp_holds_and_an_open_gripper_drops_in_mujoco():
    hand, obj, T, q = _panda_box_grasp()
    with grasp_simulator(obj, hand, MJ) as sim:
        assert isinstance(sim, MujocoGraspSimulator)
        held, disp = sim.check(T, q)
        assert held and disp.shape == (6,) and np.nanmax(disp) < 0.02
        dropped, disp_open = sim.check(T, hand.q_open)
        tested = ~np.isnan(disp_open)
        assert not dropped and disp_open[tested][-1] >= 0.02 and tested.sum() < 6
        again = sim.check(T, q)  # a fresh state each grasp: the same verdict, bit for bit
    assert again[0] == held and np.array_equal(again[1], disp, equal_nan=True)


def test_the_external_force_test_pulls_like_gravity():
    hand, obj, T, q = _panda_box_grasp()
    with grasp_simulator(obj, hand, MJ) as sim:
        held, disp = sim.check(T, q)
    with grasp_simulator(obj, hand, PhysicsSettings(engine="mujoco", test="force")) as sim:
        held_f, disp_f = sim.check(T, q)
        assert sim.model.opt.gravity.tolist() == [0, 0, 0]
    with grasp_simulator(obj, hand, PhysicsSettings(engine="mujoco", test="force", force_n=200.0)) as sim:
        held_big, _ = sim.check(T, q)  # 200 N against a 60 N squeeze with friction 0.8: it slides out
    assert held and held_f and not held_big
    np.testing.assert_allclose(disp_f, disp, atol=1e-3)  # the weight at the centre of mass is gravity


def test_seat_and_check_and_held_grasp_have_the_pybullet_meanings():
    hand = load_hand("barrett")
    obj = _box([0.06, 0.04, 0.1])
    T, q = _centred_grasp(hand, obj, depth=0.04)
    with MujocoGraspSimulator(obj, hand, MJ) as sim:
        held, disp = sim.check(T, q)
        settle = sim.last_settle_m
        seat, verdict = sim.seat_and_check(T, q, give_up_m=0.05)
        assert seat == settle and verdict[0] == held and np.array_equal(verdict[1], disp, equal_nan=True)
        seat, verdict = sim.seat_and_check(T, q, give_up_m=1e-4)
        assert verdict is None and seat >= 1e-4 and sim.last_gravity_s == 0
        sim.seat(T, q)
        T_held, q_held = sim.held_grasp()
        T_obj = np.eye(4)
        T_obj[:3, :3] = rotation_of(sim.data.qpos[sim._oq + 3:sim._oq + 7])
        T_obj[:3, 3] = sim.data.qpos[sim._oq:sim._oq + 3]
    # this world is the hand's base frame: the grasp is the base seen from the object where it is now
    np.testing.assert_allclose(T_held, np.linalg.inv(T_obj), atol=1e-9)
    assert q_held.shape == (hand.dof,) and (q_held >= hand.lower).all() and (q_held <= hand.upper).all()
    assert held


def test_the_pick_test_runs_on_mujoco():
    from tests.ngdata.test_pick import side_grasp

    fetch = load_hand("fetch")
    box = trimesh.creation.box([0.05, 0.05, 0.10])
    T_obj = np.eye(4)
    T_obj[2, 3] = 0.05
    with pick_simulator(box, 0.1, fetch, PickSettings(engine="mujoco")) as sim:
        good = sim.pick(T_obj, side_grasp(fetch), np.array([0.025]))
        beside = sim.pick(T_obj, side_grasp(fetch, dy=0.12), np.array([0.025]))
        again = sim.pick(T_obj, side_grasp(fetch), np.array([0.025]))
    assert good.success and good.reason == "held" and good.lift_m > 0.09 and not good.touches_table
    assert not beside.success and beside.lift_m < 0.01
    assert again == good  # a fresh state each pick


@pytest.mark.parametrize("settings, message", [
    (dict(engine="bullet"), "physics.engine='bullet': not a physics engine"),
    (dict(engine="mujoco", test="shake"), "physics.test='shake': not a physics test"),
    (dict(engine="pybullet", test="force"), "physics.test=force: the external-force test runs on physics.engine=mujoco"),
    (dict(engine="mujoco", force_n=-1.0), "physics.force_n=-1.0: must be a force >= 0"),
    (dict(engine="mujoco", mujoco_timestep_s=0.0), "physics.mujoco_timestep_s=0.0"),
    (dict(engine="mujoco", mujoco_solref_s=0.001), "physics.mujoco_solref_s=0.001: the contact time constant"),
    (dict(engine="mujoco", mujoco_impratio=float("nan")), "physics.mujoco_impratio=nan: must be a number > 0"),
])
def test_bad_engine_settings_are_clear_errors(settings, message):
    with pytest.raises(NgDataError, match=message.replace("(", r"\(").replace("[", r"\[")):
        PhysicsSettings(**settings)


def test_bad_pick_engine_is_a_clear_error():
    with pytest.raises(NgDataError, match="pick.engine='ode'"):
        PickSettings(engine="ode")


def test_a_missing_pybullet_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pybullet", None)
    hand, obj, *_ = _panda_box_grasp()
    with pytest.raises(NgDataError, match=r"pip install 'neuralgrasps\[pybullet\]'"):
        grasp_simulator(obj, hand, PhysicsSettings(engine="pybullet"))
    with grasp_simulator(obj, hand, MJ):  # MuJoCo needs no PyBullet
        pass


def test_an_object_of_pieces_is_one_free_body_of_several_geoms():
    post = trimesh.creation.box([0.05, 0.05, 0.10])
    ledge = trimesh.creation.box([0.05, 0.08, 0.03])
    ledge.apply_translation([0, 0.04, 0.035])
    L = trimesh.boolean.union([post, ledge], engine="manifold")
    obj = ObjectMesh("L", "test", L, np.zeros(3), "m", True, "as-is", {"mean_m": 0.0, "max_m": 0.0})
    with MujocoGraspSimulator(obj, load_hand("fetch"), MJ) as sim:
        body = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "object")
        geoms = np.flatnonzero(sim.model.geom_bodyid == body)
        assert len(geoms) > 1 and sim.model.body_mass[body] == pytest.approx(400 * L.volume)
        np.testing.assert_allclose(sim.model.body_ipos[body], L.center_mass, atol=1e-9)


def test_a_tilted_box_let_go_above_the_table_settles_flat_on_it():
    from scipy.spatial.transform import Rotation

    from ngdata.mujoco_sim import settle_on_table

    box = trimesh.creation.box((0.1, 0.06, 0.04))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("x", 20, degrees=True).as_matrix()
    T[2, 3] = 0.05
    rest = settle_on_table(box, 0.3, T)
    v = box.vertices @ rest[:3, :3].T + rest[:3, 3]
    assert abs(v[:, 2].min()) < 1e-3 and abs(rest[2, 3] - 0.02) < 1e-3  # on its largest face
    assert abs(rest[:3, 2] @ [0, 0, 1]) > 0.999
