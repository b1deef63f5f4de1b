import numpy as np
import pytest
import trimesh

from ngdata.hands import Finger, Hand, HandSpec, load_hand
from ngdata.hands.kinematics import Joint, KinematicTree, Link, transform
from ngdata.objects import ObjectMesh
from ngdata.sampler import (
    Grasp,
    SamplerSettings,
    approach,
    auto_grasp,
    candidate_poses,
    combine_fingers,
    fill_quality,
    sample_grasps,
)
from ngdata.sdfgrid import SDFGrid


def box_object(extents, centre=(0.0, 0.0, 0.0)) -> ObjectMesh:
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(centre)
    return ObjectMesh("box", "test", mesh, np.zeros(3), "m", True, "as-is", {"mean_m": 0.0, "max_m": 0.0})


def palm_pose(R, c):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    return T


def test_grid_kernel_matches_the_numpy_trilinear_reference():
    from ngdata.sdfgrid import trilinear_numpy

    obj = box_object([0.05, 0.06, 0.07], centre=(0.01, 0.0, -0.02))
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.003, margin=0.01)
    rng = np.random.default_rng(1)
    p = rng.uniform(grid.lo - 0.03, grid.hi + 0.03, (4, 500, 3))  # inside and outside the grid
    d = grid(p)
    assert d.shape == (4, 500) and ((p < grid.lo) | (p > grid.hi)).any(axis=-1).any()
    np.testing.assert_allclose(d, trilinear_numpy(grid, p), atol=1e-6)
    node = grid.lo + grid.spacing * np.array([3, 5, 7])  # at a node: the node's exact value
    assert grid(node[None])[0] == pytest.approx(grid.values[3, 5, 7], abs=1e-6)
    assert grid(np.zeros((0, 3))).shape == (0,)


def test_sdf_grid_is_close_near_the_surface_and_a_lower_bound_far_away():
    obj = box_object([0.05, 0.06, 0.07])
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.002, margin=0.02)
    rng = np.random.default_rng(0)
    near = rng.uniform(-0.05, 0.05, (5000, 3))
    assert np.abs(grid(near) - obj.signed_distance(near)).max() < 0.002
    far = rng.uniform(0.2, 0.5, (100, 3))
    assert (grid(far) <= obj.signed_distance(far) + 1e-6).all() and (grid(far) > 0).all()


def test_cached_sdf_grid_is_reused_and_a_bad_file_recomputed(tmp_path, monkeypatch):
    from ngdata import sdfgrid

    monkeypatch.setenv("NGDATA_CACHE", str(tmp_path))
    obj = box_object([0.05, 0.06, 0.07])
    fresh = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.004, margin=0.01)
    cached = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.004, margin=0.01, cache=True)
    files = list((tmp_path / "sdfgrid").glob("*.npy"))
    assert len(files) == 1 and np.array_equal(np.load(files[0]), fresh.values)
    np.save(files[0], np.full(cached.values.shape, 7.0, np.float32))  # the next one must read the file
    assert (SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.004, margin=0.01, cache=True).values == 7).all()
    other = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.005, margin=0.01, cache=True)  # another key
    assert len(list((tmp_path / "sdfgrid").glob("*.npy"))) == 2 and other.values.shape != fresh.values.shape
    np.save(files[0], np.zeros((2, 2, 2), np.float32))  # a file of the wrong shape is recomputed
    again = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.004, margin=0.01, cache=True)
    assert np.array_equal(again.values, fresh.values)
    files[0].write_bytes(b"not an array")  # an unreadable file likewise
    assert np.array_equal(SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.004, margin=0.01, cache=True).values,
                          fresh.values)
    assert files[0] == sdfgrid._cache_path(obj.mesh.vertices, obj.mesh.faces, 0.004, 0.01)


def test_candidates_are_seeded_and_well_formed():
    obj = box_object([0.05, 0.06, 0.07])
    hand = load_hand("panda")
    a = candidate_poses(obj, hand, 64, np.random.default_rng(5), SamplerSettings())
    b = candidate_poses(obj, hand, 64, np.random.default_rng(5), SamplerSettings())
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    R, aim, q = a
    np.testing.assert_allclose(np.einsum("bij,bik->bjk", R, R), np.tile(np.eye(3), (64, 1, 1)), atol=1e-9)
    assert (q >= hand.lower).all() and (q <= hand.upper).all()


def test_approach_stops_at_first_contact():
    obj = box_object([0.04, 0.04, 0.04])
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces)
    hand = load_hand("panda")
    R = np.array([[[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]]])  # approach straight down
    q = hand.q_open[None]
    s = SamplerSettings(standoff_max_m=0.0)
    c, status = approach(grid, hand, R, np.array([[0, 0, 0.02]]), q, 0.035, s, np.random.default_rng(0))
    assert status[0] == 0
    T = palm_pose(R[0], c[0]) @ np.linalg.inv(hand.T_base_palm)
    clearance = obj.signed_distance(hand.pose(T, q).points[0]).min()
    assert 0 <= clearance <= s.contact_tol_m + 1e-4  # touching, not penetrating


def test_parallel_jaw_closes_on_an_off_centre_box_and_recentres():
    hand = load_hand("panda")
    width = 0.05
    obj = box_object([width, 0.02, 0.02], centre=(0.008, 0.0, 0.0))  # 8 mm off the gripper's centre
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces)
    # palm y (closing axis) along world x, fingers reaching down over the box
    R = np.array([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]])
    tip = hand.pose(np.linalg.inv(hand.T_base_palm), hand.q_open).points[0, :, 2].max()
    T = (palm_pose(R, [0, 0, tip - 0.01]) @ np.linalg.inv(hand.T_base_palm))[None]
    q_f = auto_grasp(grid, hand, T, hand.q_open[None], SamplerSettings())
    q, T2 = combine_fingers(hand, hand.q_open[None], q_f, T)
    assert 2 * q[0, 0] == pytest.approx(width, abs=0.003)  # the aperture closed onto the box
    d = obj.signed_distance(hand.pose(T2, q).points[0])
    for link in ("panda_leftfinger", "panda_rightfinger"):
        on_link = hand.pose(T2, q).link_ids == hand.tree.link_index[link]
        assert -0.002 < d[on_link].min() < 0.003  # both fingers touch after re-centring


def _toy_hand():
    """A palm and one two-link finger that curls about y (each link 5 cm long)."""
    def bar(length):
        m = trimesh.creation.box(extents=[length, 0.01, 0.01])
        m.apply_translation([length / 2, 0, 0])
        return m

    palm = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    links = {"palm": Link("palm"), "prox": Link("prox"), "dist": Link("dist")}
    joints = [Joint("j1", "revolute", "palm", "prox", transform(None, [0.01, 0, 0]), np.array([0, -1.0, 0]), 0, 1.5),
              Joint("j2", "revolute", "prox", "dist", transform(None, [0.05, 0, 0]), np.array([0, -1.0, 0]), 0, 1.5)]
    tree = KinematicTree("palm", links, joints)
    meshes = {"palm": palm, "prox": bar(0.05), "dist": bar(0.05)}
    spec = HandSpec("toy", "toy", "palm", (Finger("f", {"j1": 1.0, "j2": 1.0}, ("prox", "dist")),), {},
                    np.eye(4), {"package": "test", "version": "0", "file": "-"}, "test")
    return Hand(spec, tree, meshes, surface_points=1024)


def test_auto_grasp_stops_a_touching_link_and_keeps_closing_distal_joints():
    hand = _toy_hand()
    # an obstacle above the proximal link: it touches after the finger lifts ~0.2 rad
    obj = box_object([0.03, 0.05, 0.01], centre=(0.035, 0.0, 0.018))
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.001)
    q = auto_grasp(grid, hand, np.eye(4)[None], np.zeros((1, 2)), SamplerSettings(close_iters=400))[0, 0]
    assert 0.1 < q[0] < 0.35  # the proximal joint stopped when its link touched
    assert q[1] > q[0] + 0.3  # the distal joint kept closing after that
    posed = hand.pose(np.eye(4), q)
    d = obj.signed_distance(posed.points[0])
    assert d[posed.link_ids == hand.tree.link_index["prox"]].min() > -0.001


def test_sample_grasps_is_reproducible_and_force_closure():
    obj = box_object([0.05, 0.05, 0.05])
    s = SamplerSettings(max_candidates=256, batch=128, accept_factor=100)
    a = sample_grasps(obj, "panda", 5, np.random.default_rng(3), s)
    b = sample_grasps(obj, "panda", 5, np.random.default_rng(3), s)
    assert a.accepted > 5 and a.accepted == b.accepted
    np.testing.assert_array_equal(np.array([g.q for g in a.grasps]), np.array([g.q for g in b.grasps]))
    assert all(g.epsilon_l1 is None for g in a.grasps)  # the hull waits until a grasp needs it
    fill_quality(a.grasps, obj.max_radius_m, s)
    assert all(g.epsilon_l1 > 0 and g.volume_l1 > 0 for g in a.grasps)  # the program's verdict, the hull's epsilon
    hand = load_hand("panda", surface_points=8000)
    for g in a.grasps[:5]:  # exact check with denser samples than the sampler used
        assert obj.signed_distance(hand.pose(g.T_base, g.q).points[0]).min() > -s.penetration_tol_m - 1e-3
    assert sum(a.rejected.values()) + a.accepted == a.candidates


def test_an_object_too_big_for_the_gripper_yields_nothing():
    obj = box_object([0.3, 0.3, 0.3])
    r = sample_grasps(obj, "panda", 5, np.random.default_rng(0), SamplerSettings(max_candidates=128, batch=128))
    assert r.accepted == 0 and r.rejected["too_few_contacts"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("hand", ["fetch", "panda", "barrett", "allegro", "human"])
def test_every_hand_finds_force_closure_grasps_on_the_cracker_box(hand):
    from ngdata.objects import load_object

    obj = load_object("cracker_box")
    r = sample_grasps(obj, hand, 10, np.random.default_rng(0), SamplerSettings(max_candidates=2048, accept_factor=1))
    assert r.accepted >= 10
    fill_quality(r.grasps, obj.max_radius_m, SamplerSettings())
    assert all(g.epsilon_l1 > 0 for g in r.grasps)


def test_contacts_of_a_link_are_the_deepest_that_keep_their_spacing():
    from ngdata.sampler import _spread_out

    # one point per metre along x, depths 0..5: with 1.5 m spacing the deepest (most negative)
    # is taken, its neighbours are skipped, then the next free one
    x = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0], [5, 0, 0]])
    depth = np.array([-5.0, -4, -3, -2, -1, 0])
    assert _spread_out(x, depth, 1.5, 3) == [0, 2, 4]
    assert _spread_out(x, depth, 1.5, 2) == [0, 2]
    assert _spread_out(x, depth, 10.0, 3) == [0]
    assert _spread_out(x, depth, 0.0, 3) == [0, 1, 2]  # no spacing: the three deepest
    rng = np.random.default_rng(0)  # against the plain greedy loop
    for _ in range(50):
        p, d = rng.uniform(0, 0.03, (40, 3)), rng.normal(size=40)
        ref: list[int] = []
        for i in np.argsort(d):
            if all(np.linalg.norm(p[i] - p[j]) >= 0.01 for j in ref):
                ref.append(int(i))
            if len(ref) == 4:
                break
        assert _spread_out(p, d, 0.01, 4) == ref


def test_fill_top_quality_ranks_the_best_exactly_with_fewer_hulls():
    from ngdata.sampler import fill_top_quality

    obj = box_object([0.06, 0.16, 0.2])
    s = SamplerSettings(max_candidates=512, accept_factor=1000)
    grasps = sample_grasps(obj, "human", 5, np.random.default_rng(2), s).grasps
    assert len(grasps) > 20
    ref = [Grasp(**{**g.__dict__}) for g in grasps]  # copies, filled in full
    fill_quality(ref, obj.max_radius_m, s)
    exact = np.array([g.epsilon_l1 for g in ref])
    k = len(grasps) // 4
    values = fill_top_quality(grasps, k, obj.max_radius_m, s)
    top = np.argsort(-exact, kind="stable")[:k]
    np.testing.assert_array_equal(np.argsort(-values, kind="stable")[:k], top)  # the same top k, same order
    np.testing.assert_allclose(values[top], exact[top])
    assert (values >= exact * (1 - 1e-7)).all()  # elsewhere a bound from above
    hulls = sum(g.epsilon_l1 is not None for g in grasps)
    assert k <= hulls < len(grasps)  # and not every hull was built
    unknown = values[[g.epsilon_l1 is None for g in grasps]]
    assert (unknown < exact[top].min()).all()


def _frame(z, y) -> np.ndarray:
    z, y = np.asarray(z, float), np.asarray(y, float)
    return np.stack([np.cross(y, z), y, z], axis=-1)


def test_approach_classes_name_the_face_and_the_roll():
    from ngdata.sampler import APPROACH_CLASSES, approach_classes

    axes = np.eye(3)
    R = np.array([_frame([1, 0, 0], [0, 0, 1]), _frame([0, -1, 0], [1, 0, 0]), _frame([0, -1, 0], [-1, 0, 0])])
    assert approach_classes(R, axes).tolist() == [5, 6, 6]  # +x face, fingers along z; -y face along x (either way)
    E = np.eye(3)
    frames = [_frame(s * E[i], t * E[j]) for i in range(3) for j in range(3) if i != j for s in (1, -1) for t in (1, -1)]
    ids = approach_classes(np.array(frames), axes)
    assert len(set(ids.tolist())) == 12 and ids.min() >= 0 and ids.max() < APPROACH_CLASSES
    turn = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]  # classes follow the object's axes
    np.testing.assert_array_equal(approach_classes(turn @ np.array(frames), (turn @ axes.T).T), ids)


def test_the_adaptive_proposal_draws_more_where_grasps_were_accepted():
    from ngdata.sampler import ApproachProposal

    obj = box_object([0.04, 0.12, 0.16])
    hand = load_hand("panda")
    s = SamplerSettings()
    axes = obj.mesh.principal_inertia_vectors
    base = ApproachProposal(axes, floor=1.0)  # no adaptation: the base proposal's draws, exactly
    for x, y in zip(base.draw(obj, hand, 64, np.random.default_rng(2), s)[:3],
                    candidate_poses(obj, hand, 64, np.random.default_rng(2), s), strict=True):
        np.testing.assert_array_equal(x, y)
    p = ApproachProposal(axes, floor=0.1, oversample=4, prior=20.0)
    assert p.weights() is None  # nothing accepted yet: the base proposal
    *_, cls0 = p.draw(obj, hand, 2048, np.random.default_rng(3), s)
    favoured = int(np.bincount(cls0).argmax())
    p.update(cls0, cls0 == favoured)  # one class accepted every time, the others never
    w = p.weights()
    tried = np.bincount(cls0, minlength=18) > 0
    others = tried & (np.arange(18) != favoured)
    assert w[favoured] == w.max() and np.allclose(w[others], 0.1 * w.max())  # tried, never accepted: the floor
    assert np.allclose(w[~tried], np.mean(cls0 == favoured))  # never tried: the overall rate
    a = p.draw(obj, hand, 512, np.random.default_rng(4), s)
    b = p.draw(obj, hand, 512, np.random.default_rng(4), s)
    for x, y in zip(a, b, strict=True):  # seeded
        np.testing.assert_array_equal(x, y)
    base_share = np.bincount(cls0, minlength=18) / len(cls0)
    share = np.bincount(a[3], minlength=18) / len(a[3])
    assert share[favoured] > 2 * base_share[favoured]
    assert (share[base_share > 0.05] > 0).all()  # the floor: every common class is still tried
    p.seated = np.zeros(18, int)
    assert p.successes() is p.accepted  # nothing seated yet: the accepted count
    other = int(np.flatnonzero(others)[0])
    p.seated[other] = 3  # once the seat test has seated grasps, they are the successes
    assert p.weights().argmax() == other and np.isclose(p.weights()[favoured], 0.1 * p.weights().max())


def test_sampling_with_adaptation_is_reproducible_and_counts_its_classes():
    from ngdata.errors import NgDataError

    obj = box_object([0.04, 0.06, 0.07])
    s = SamplerSettings(max_candidates=384, batch=128, accept_factor=100, adapt_floor={"panda": 0.1})
    a = sample_grasps(obj, "panda", 5, np.random.default_rng(3), s)
    b = sample_grasps(obj, "panda", 5, np.random.default_rng(3), s)
    assert a.accepted > 5 and a.accepted == b.accepted
    np.testing.assert_array_equal(np.array([g.T_base for g in a.grasps]), np.array([g.T_base for g in b.grasps]))
    assert a.approach_tried.sum() == a.candidates and a.approach_accepted.sum() == a.accepted
    plain = sample_grasps(obj, "panda", 5, np.random.default_rng(3), SamplerSettings(
        max_candidates=384, batch=128, accept_factor=100))
    assert [g.candidate for g in plain.grasps[:3]] == [g.candidate for g in a.grasps[:3]]  # the first batch is shared
    with pytest.raises(NgDataError, match=r"sampler.adapt_floor.panda=0"):
        sample_grasps(obj, "panda", 5, np.random.default_rng(3), SamplerSettings(adapt_floor={"panda": 0.0}))
