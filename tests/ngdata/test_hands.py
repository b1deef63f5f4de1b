import numpy as np
import pytest

from ngdata.errors import NgDataError, UnknownNameError
from ngdata.hands import HAND_NAMES, load_hand
from ngdata.hands.specs import BARRETT_DISTAL_RATIO


def _gap(hand, q, first: str, second: str) -> float:
    """Distance between two finger links' facing surfaces along the palm's closing axis (+y)."""
    posed = hand.pose(np.linalg.inv(hand.T_base_palm), q)  # palm frame = object frame
    y = posed.points[0, :, 1]
    a = y[posed.link_ids == hand.tree.link_index[first]]
    b = y[posed.link_ids == hand.tree.link_index[second]]
    return float(a.min() - b.max())


def test_panda_finger_gap_spans_0_to_8_cm():
    h = load_hand("panda", surface_points=8000)
    closed = _gap(h, [h.lower[0]], "panda_leftfinger", "panda_rightfinger")
    opened = _gap(h, [h.upper[0]], "panda_leftfinger", "panda_rightfinger")
    assert abs(closed) < 1.5e-3
    assert abs(opened - 0.08) < 1.5e-3


def test_fetch_finger_gap_spans_0_to_10_cm():
    h = load_hand("fetch", surface_points=8000)
    closed = _gap(h, [h.lower[0]], "robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
    opened = _gap(h, [h.upper[0]], "robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
    assert abs(closed) < 2.5e-3
    assert abs(opened - 0.10) < 2.5e-3


def test_barrett_distal_follows_proximal_at_0344():
    h = load_hand("barrett")
    q = h.close_along_synergy(0.5)[0]
    for k in (1, 2, 3):
        med = q[h.joint_names.index(f"finger_{k}_med_joint")]
        dist = q[h.joint_names.index(f"finger_{k}_dist_joint")]
        assert med == pytest.approx(-0.5) and dist == pytest.approx(-0.5 * BARRETT_DISTAL_RATIO)
    # the spread turns fingers 1 and 2 in opposite directions (one motor)
    T = h.tree.link_transforms(np.array([[-1.0] + [0] * 6]))[0]
    T0 = h.tree.link_transforms(np.zeros((1, 7)))[0]
    r1 = T[h.tree.link_index["finger_1_prox_link"], :3, :3] @ T0[h.tree.link_index["finger_1_prox_link"], :3, :3].T
    r2 = T[h.tree.link_index["finger_2_prox_link"], :3, :3] @ T0[h.tree.link_index["finger_2_prox_link"], :3, :3].T
    a1 = np.arctan2(r1[1, 0], r1[0, 0])
    a2 = np.arctan2(r2[1, 0], r2[0, 0])
    assert a1 == pytest.approx(-a2, abs=1e-9) and abs(a1) == pytest.approx(1.0, abs=1e-9)


def test_allegro_finger_lengths_from_forward_kinematics():
    h = load_hand("allegro")
    assert h.dof == 16
    link = h.tree.link_index

    def tip_from_joint1(q):
        T = h.tree.link_transforms(q[None])[0]
        return np.linalg.norm(T[link["link_3.0_tip"], :3, 3] - T[link["link_1.0"], :3, 3])

    q = np.zeros(16)
    assert tip_from_joint1(q) == pytest.approx(0.054 + 0.0384 + 0.0267, abs=1e-9)
    q[h.joint_names.index("joint_2.0")] = np.pi / 2  # a right angle at the middle joint
    assert tip_from_joint1(q) == pytest.approx(np.hypot(0.054, 0.0384 + 0.0267), abs=1e-9)


def test_human_hand_is_anthropomorphic():
    h = load_hand("human")
    assert h.dof >= 15
    posed = h.pose(np.eye(4), np.zeros(h.dof))
    along = posed.points[0] @ np.array([1.0, 0, 0])  # base x: wrist -> fingers
    length = along.max() - 0.0  # from the wrist joint to the middle fingertip
    assert 0.17 <= length <= 0.21
    palm = posed.points[0, posed.link_ids == h.tree.link_index["palm"]]
    assert 0.07 <= np.ptp(palm[:, 1]) <= 0.10  # palm breadth across the knuckles
    assert 0.03 <= np.ptp(palm[:, 2]) <= 0.06  # palm thickness
    # flexion curls the fingers towards the palm (+z of the base frame)
    q = np.zeros(h.dof)
    q[h.joint_names.index("index_mcp_flex")] = 1.2
    tip = posed.link_ids == h.tree.link_index["index_distal"]
    z0 = posed.points[0, tip, 2].mean()
    z1 = h.pose(np.eye(4), q).points[0, tip, 2].mean()
    assert z1 > z0 + 0.03
    lo, hi = h.lower[h.joint_names.index("index_pip")], h.upper[h.joint_names.index("index_pip")]
    assert lo == 0.0 and 1.7 < hi < 2.0  # a human PIP range, radians


@pytest.mark.parametrize("name", HAND_NAMES)
@pytest.mark.parametrize("preset", ["open", "mid", "closed"])
def test_posed_meshes_are_watertight(name, preset):
    h = load_hand(name)
    m = h.mesh(np.eye(4), h.preset(preset))
    assert m.is_watertight and m.volume > 0


@pytest.mark.parametrize("name", HAND_NAMES)
def test_batched_pose_matches_single_poses_and_moves_rigidly(name):
    h = load_hand(name)
    rng = np.random.default_rng(0)
    B = 5
    q = rng.uniform(h.lower, h.upper, (B, h.dof))
    angles = rng.uniform(-np.pi, np.pi, B)
    T = np.tile(np.eye(4), (B, 1, 1))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = np.cos(angles), -np.sin(angles), np.sin(angles), np.cos(angles)
    T[:, :3, 3] = rng.normal(0, 0.1, (B, 3))
    batch = h.pose(T, q)
    assert batch.points.shape == (B, len(h.surface_link_ids), 3)
    for b in range(B):
        one = h.pose(T[b], q[b])
        np.testing.assert_allclose(one.points[0], batch.points[b], atol=1e-12)
        local = h.pose(np.eye(4), q[b]).points[0]
        np.testing.assert_allclose(local @ T[b, :3, :3].T + T[b, :3, 3], batch.points[b], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(batch.normals, axis=-1), 1.0, atol=1e-9)


@pytest.mark.parametrize("name", HAND_NAMES)
def test_interface_is_uniform(name):
    h = load_hand(name)
    assert len(h.joint_names) == h.dof == len(h.lower) == len(h.upper) == len(h.q_open)
    assert (h.lower <= h.q_open).all() and (h.q_open <= h.upper).all()
    assert np.allclose(np.linalg.det(h.T_base_palm[:3, :3]), 1.0)
    assert any(np.any(h.synergy_vector(f.name)) for f in h.spec.fingers)
    assert set(h.contact_links) == set(h.mesh_links) and h.palm_links
    closed = h.preset("closed")
    assert not np.allclose(closed, h.q_open)
    assert h.spec.license and h.spec.source["version"]


def test_bad_joint_vectors_name_the_joint():
    h = load_hand("allegro")
    with pytest.raises(NgDataError, match="16"):
        h.pose(np.eye(4), np.zeros(5))
    q = h.q_open.copy()
    q[h.joint_names.index("joint_2.0")] = 3.0
    with pytest.raises(NgDataError, match="joint_2.0"):
        h.pose(np.eye(4), q)


def test_unknown_hand_lists_the_valid_names():
    with pytest.raises(UnknownNameError, match="fetch, panda, barrett, allegro, human"):
        load_hand("shadow")


def test_the_hand_cache_is_keyed_by_the_geometry_libraries(monkeypatch):
    """A manifold3d or trimesh release can change the processed links (manifold3d 4.0 did): the
    cache file and the URDF folder name the installed versions, so an upgrade rebuilds them."""
    from ngdata.hands import specs

    real = specs.package_version
    assert load_hand("fetch").provenance["geometry_libraries"]["trimesh"] == real("trimesh")
    before = specs._cache_file("fetch", "asset")
    assert f"manifold3d{real('manifold3d')}" in before.name and "trimesh" in before.name
    monkeypatch.setattr(specs, "package_version", lambda d: "99.0" if d == "manifold3d" else real(d))
    after = specs._cache_file("fetch", "asset")
    assert after != before and "manifold3d99.0" in after.name


# --- the Franka Panda from example-robot-data (not pybullet_data) ------------------------------

#: The processed links of the previous source (pybullet_data's panda.urdf, pybullet 3.2.7), from
#: bench/panda_source.py: volume (m^3) and bounds (m) in each link's frame. The new source matches
#: them to under a micrometre (Hausdorff 0.7 um); the tolerances below leave room for a release.
PANDA_REFERENCE = {
    "panda_hand": (7.139374e-4, [[-0.03152, -0.103946, -0.025946], [0.031525, 0.10057, 0.066]]),
    "panda_leftfinger": (1.1221015e-5, [[-0.010501, -8.4e-05, 0.000133], [0.010502, 0.026345, 0.0539]]),
    "panda_rightfinger": (1.1221015e-5, [[-0.010502, -0.026345, 0.000133], [0.010501, 8.4e-05, 0.0539]]),
}
PANDA_TOL_M = 1e-5


def test_panda_loads_with_pybullet_blocked(tmp_path, monkeypatch):
    """The Panda comes from the example-robot-data wheel: it loads and processes with neither
    pybullet nor pybullet_data importable or findable."""
    import json
    import sys

    from ngdata import assets
    from ngdata.errors import AssetError
    from ngdata.hands import specs

    monkeypatch.setitem(sys.modules, "pybullet", None)
    monkeypatch.setitem(sys.modules, "pybullet_data", None)
    real = assets.package_dir

    def no_pybullet(module):
        if module.startswith("pybullet"):
            raise AssetError(f"package {module!r} is not installed")
        return real(module)

    monkeypatch.setattr(assets, "package_dir", no_pybullet)
    monkeypatch.setattr(specs, "_cache_file", lambda name, key: tmp_path / f"{name}-{key}.npz")  # process anew
    specs._build.cache_clear()
    try:
        h = load_hand("panda")
    finally:
        specs._build.cache_clear()
    assert h.provenance["asset"].startswith("example-robot-data-6.0.0")
    assert h.spec.source["package"] == "example-robot-data" and "Apache-2.0" in h.spec.license
    assert "pybullet" not in json.dumps(h.provenance, default=str)
    assert h.tree.link_names == ["panda_hand", "panda_leftfinger", "panda_rightfinger"]
    for name, (volume, bounds) in PANDA_REFERENCE.items():
        m = h.link_meshes[name]
        assert m.is_watertight and m.is_winding_consistent
        assert m.volume == pytest.approx(volume, rel=1e-3)
        np.testing.assert_allclose(m.bounds, bounds, atol=PANDA_TOL_M)


def test_hands_package_never_names_pybullet():
    from pathlib import Path

    import ngdata.hands

    for path in Path(ngdata.hands.__file__).parent.glob("*.py"):
        text = path.read_text()
        assert "pybullet_data" not in text and "import pybullet" not in text, path.name


def test_panda_joints_are_the_frankas():
    h = load_hand("panda")
    assert h.joint_names == ["panda_finger_joint1"]
    assert h.lower.tolist() == [0.0] and h.upper.tolist() == [0.04]  # 0..4 cm per finger
    joints = {j.name: j for j in h.tree.joints}
    j1, j2 = joints["panda_finger_joint1"], joints["panda_finger_joint2"]
    assert j1.kind == j2.kind == "prismatic" and j2.mimic == ("panda_finger_joint1", 1.0, 0.0)
    np.testing.assert_allclose(j1.axis, [0, 1, 0])
    np.testing.assert_allclose(j2.axis, [0, -1, 0])
    for j in (j1, j2):
        np.testing.assert_allclose(j.origin, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.0584], [0, 0, 0, 1.0]]))
    np.testing.assert_allclose(h.T_base_palm[:3, 3], [0, 0, 0.066], atol=1e-6)  # the hand's front face


def test_panda_posed_links_match_the_reference():
    """Posed at three apertures, each link's bounds are the previous source's, moved by the joints."""
    h = load_hand("panda")
    for q in (0.0, 0.02, 0.04):
        posed = h.link_meshes_posed(np.eye(4), [q])
        for name, (_volume, bounds) in PANDA_REFERENCE.items():
            shift = {"panda_hand": 0.0, "panda_leftfinger": q, "panda_rightfinger": -q}[name]
            z = 0.0 if name == "panda_hand" else 0.0584
            expected = np.asarray(bounds) + [0.0, shift, z]
            np.testing.assert_allclose(posed[name].bounds, expected, atol=PANDA_TOL_M)


def test_panda_surface_matches_pybullet_data_where_installed():
    """Where pybullet_data is still installed: the processed links against its panda.urdf's, as
    bench/panda_source.py measures them (there: symmetric Hausdorff 0.7 um)."""
    import trimesh

    pytest.importorskip("pybullet_data")
    from ngdata.assets import package_dir
    from ngdata.hands.description import parse_urdf
    from ngdata.hands.hand import link_solid

    links, _ = parse_urdf(package_dir("pybullet_data") / "franka_panda" / "panda.urdf", "panda_hand")
    h = load_hand("panda")
    for name in PANDA_REFERENCE:
        old, _ = link_solid([g.mesh for g in links[name].geoms], name)
        new = h.link_meshes[name]
        for a, b in ((old, new), (new, old)):
            pts = np.concatenate([trimesh.sample.sample_surface(a, 2000, seed=0)[0], a.vertices])
            _, d, _ = trimesh.proximity.closest_point(b, pts)
            assert d.max() < PANDA_TOL_M, name


# -- base poses and joint vectors are checked before posing (issue 42) ---------------------------
def _rotation(seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix()


def _bad_T(kind: str) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rotation(1)
    T[:3, 3] = [0.1, 0.0, 0.2]
    if kind == "nan":
        T[0, 3] = np.nan
    elif kind == "inf":
        T[1, 1] = np.inf
    elif kind == "scaled":
        T[:3, :3] *= 1.01
    elif kind == "sheared":
        T[0, 1] += 1e-3
    elif kind == "reflection":
        T[:3, 0] *= -1
    elif kind == "last_row":
        T[3] = [0, 0, 0.5, 1]
    elif kind == "projective":
        T[3, 3] = 2.0
    return T


@pytest.mark.parametrize("kind, words", [
    ("nan", "non-finite"), ("inf", "non-finite"), ("scaled", "not orthonormal"), ("sheared", "not orthonormal"),
    ("reflection", "det"), ("last_row", "last row"), ("projective", "last row"),
])
def test_pose_refuses_a_base_pose_that_is_not_rigid_and_finite(kind, words):
    h = load_hand("panda")
    T = np.stack([np.eye(4), _bad_T(kind), np.eye(4)])
    q = np.tile(h.q_open, (3, 1))
    with pytest.raises(NgDataError, match=words) as err:
        h.pose(T, q)
    assert "T_base" in str(err.value) and "\n" not in str(err.value)
    if kind not in ("nan", "inf"):
        assert "index 1 of 3" in str(err.value)
    with pytest.raises(NgDataError, match=words):
        h.mesh(_bad_T(kind), h.q_open)
    with pytest.raises(NgDataError, match=words):
        h.link_meshes_posed(_bad_T(kind), h.q_open)


@pytest.mark.parametrize("T", [np.eye(3), np.eye(4)[:3], np.zeros((2, 3, 4, 4)), np.eye(4).ravel(), [[1, 2], [3, 4]]])
def test_pose_refuses_a_base_pose_of_the_wrong_shape(T):
    h = load_hand("panda")
    for call in (h.pose, h.mesh, h.link_meshes_posed):
        with pytest.raises(NgDataError, match=r"T_base has shape .* expected \(4, 4\) or \(B, 4, 4\)"):
            call(T, h.q_open)


def test_pose_refuses_text_and_bad_joint_vectors():
    h = load_hand("allegro")
    with pytest.raises(NgDataError, match="T_base is not an array of numbers"):
        h.pose("identity", h.q_open)
    with pytest.raises(NgDataError, match="q .*not an array of numbers"):
        h.pose(np.eye(4), ["a"] * h.dof)
    with pytest.raises(NgDataError, match=f"expected {h.dof}"):
        h.pose(np.eye(4), h.q_open[:-1])
    with pytest.raises(NgDataError, match=f"expected {h.dof}"):
        h.link_meshes_posed(np.eye(4), np.zeros(h.dof + 1))
    bad = h.q_open.copy()
    bad[2] = np.nan
    with pytest.raises(NgDataError, match="non-finite"):
        h.pose(np.eye(4), bad)
    with pytest.raises(NgDataError, match="one pose wanted"):
        h.link_meshes_posed(np.stack([np.eye(4)] * 2), h.q_open)
    with pytest.raises(NgDataError, match=r"T_base of shape \(2, 4, 4\) holds 2 base poses but q of shape "
                                          rf"\(3, {h.dof}\) holds 3 joint vectors"):
        h.pose(np.stack([np.eye(4)] * 2), np.tile(h.q_open, (3, 1)))
    assert h.pose(np.stack([np.eye(4)] * 2), h.q_open[None]).points.shape[0] == 2  # one of either is paired
    assert h.pose(np.eye(4)[None], np.tile(h.q_open, (3, 1))).points.shape[0] == 3


def test_pose_accepts_float32_and_nearly_rigid_poses():
    """Poses made by the code itself (float32 stores, composed transforms) are within the tolerance."""
    from ngdata.hands.hand import RIGID_TOL

    h = load_hand("panda")
    T = np.tile(np.eye(4), (64, 1, 1))
    T[:, :3, :3] = np.stack([_rotation(s) for s in range(64)])
    T[:, :3, 3] = np.random.default_rng(0).normal(0, 0.1, (64, 3))
    composed = T.copy()
    for _ in range(20):  # 20 chained float32 products of rigid transforms
        composed = (composed.astype(np.float32) @ np.linalg.inv(T).astype(np.float32) @ T.astype(np.float32))
    q = np.tile(h.q_open, (64, 1))
    for poses in (T.astype(np.float32), composed, T + RIGID_TOL / 10):
        got = h.pose(poses, q)
        assert np.isfinite(got.points).all()
    np.testing.assert_allclose(h.pose(T.astype(np.float32), q).points, h.pose(T, q).points, atol=1e-5)
    h.mesh(T[0].astype(np.float32), h.q_open)  # and one pose of a batch of one
    h.link_meshes_posed(T[:1], h.q_open[None])
