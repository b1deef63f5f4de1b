import importlib.util

import numpy as np
import pytest
import trimesh

from ngdata.hands import load_hand
from ngdata.pick import PickSimulator, standoff_pose, table_pose

needs_pybullet = pytest.mark.skipif(importlib.util.find_spec("pybullet") is None,
                                    reason="PyBullet is an optional extra (neuralgrasps[pybullet])")


@pytest.fixture(scope="module")
def fetch():
    return load_hand("fetch")


def side_grasp(hand, dy=0.0, z=0.05):
    """Fetch palm 5 mm from the -x face of an upright 5 x 5 x 10 cm box, closing along y."""
    R = np.column_stack([[0, 0, -1], [0, 1, 0], [1, 0, 0]]).astype(float)
    T_palm = np.eye(4)
    T_palm[:3, :3] = R
    T_palm[:3, 3] = [-0.030, dy, z]
    return T_palm @ np.linalg.inv(hand.T_base_palm)


@needs_pybullet
def test_pick_lifts_a_box_with_a_good_grasp_and_not_with_a_bad_one(fetch):
    box = trimesh.creation.box([0.05, 0.05, 0.10])
    T_obj = np.eye(4)
    T_obj[2, 3] = 0.05
    with PickSimulator(box, 0.1, fetch) as sim:
        good = sim.pick(T_obj, side_grasp(fetch), np.array([0.025]))
        beside = sim.pick(T_obj, side_grasp(fetch, dy=0.12), np.array([0.025]))  # fingers close on air
    assert good.success and good.reason == "held" and good.lift_m > 0.09
    assert not beside.success and beside.lift_m < 0.01


def test_standoff_backs_off_along_the_approach_axis(fetch):
    T = side_grasp(fetch)
    S = standoff_pose(T, fetch.approach_axis_base, 0.1)
    palm = lambda X: (X @ fetch.T_base_palm)[:3, 3]  # noqa: E731
    assert np.allclose(palm(S) - palm(T), [-0.1, 0, 0], atol=1e-9)  # approach is +x here


@needs_pybullet
def test_table_pose_rests_on_the_table():
    box = trimesh.creation.box([0.05, 0.05, 0.10])
    T = table_pose(box, yaw_rad=0.3, xy_m=(0.1, 0.0))
    placed = box.copy().apply_transform(T)
    assert abs(placed.bounds[0, 2]) < 1e-9
    assert np.allclose(placed.bounds.mean(0)[:2], [0.1, 0.0], atol=1e-9)
    with pytest.raises(ValueError, match="mass_kg"):
        PickSimulator(box, 0.0, load_hand("fetch"))


@needs_pybullet
def test_a_pick_does_not_depend_on_the_picks_before_it(fetch):
    """Each pick gets a fresh world, so one arm of an experiment (baseline, with contact, true
    pose) cannot change another's verdict through the simulator's leftovers (in one world,
    Bullet's contact caches and warm starts moved this pick's lift by up to 1.6 mm)."""
    post = trimesh.creation.box([0.05, 0.05, 0.10])
    ledge = trimesh.creation.box([0.05, 0.08, 0.03])
    ledge.apply_translation([0, 0.04, 0.035])
    L = trimesh.boolean.union([post, ledge], engine="manifold")  # concave: a compound of pieces
    T_obj = np.eye(4)
    T_obj[2, 3] = 0.05
    grasp = side_grasp(fetch, 0.02, 0.03)
    with PickSimulator(L, 0.1, fetch) as sim:
        fresh = sim.pick(T_obj, grasp, np.array([0.025]))
    with PickSimulator(L, 0.1, fetch) as sim:
        sim.pick(T_obj, side_grasp(fetch), np.array([0.025]))
        sim.pick(T_obj, side_grasp(fetch, 0.03, 0.06), np.array([0.025]))
        after = sim.pick(T_obj, grasp, np.array([0.025]))
    assert fresh.success and fresh == after  # to the last bit of the lift


@needs_pybullet
def test_friction_anchors_keep_a_tilted_grip_of_a_flat_box_whatever_its_yaw(fetch):
    """The one held Fetch grasp that clears the table under the lying gelatin box (tilted 42 degrees
    down across its top, from the sampler benchmark): without friction anchors the box creeps out of
    the fingers during the hold at half of the table yaws, with them (the default, as in the physics
    check that labelled the grasp) it stays in the hand."""
    from ngdata.objects import load_object
    from ngdata.physics import object_mass
    from ngdata.pick import PickSettings, place_on_table, stable_poses

    T_base = np.array([[0.3009, 0.9344, 0.1906, -0.0224], [-0.6817, 0.3505, -0.6422, 0.0601],
                       [-0.6669, 0.0633, 0.7425, 0.0320], [0.0, 0.0, 0.0, 1.0]])  # object frame, metres
    T_base[:3, :3] = np.linalg.svd(T_base[:3, :3])[0] @ np.linalg.svd(T_base[:3, :3])[2]  # re-orthonormalised
    q = np.array([0.0338])
    obj = load_object("gelatin_box")
    flat = stable_poses(obj.mesh, n=1, seed=0)[0]
    held = {}
    for anchor in (False, True):
        with PickSimulator(obj.mesh, object_mass(obj), fetch, PickSettings(friction_anchor=anchor)) as sim:
            scenes = [place_on_table(obj.mesh, flat, yaw) for yaw in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
            held[anchor] = sum(sim.pick(T, T @ T_base, q).success for T in scenes)
    assert PickSettings().friction_anchor
    assert held[True] >= 7 and held[False] <= 5, held
