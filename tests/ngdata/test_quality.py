import numpy as np
import pytest

from ngdata.quality import contact_wrenches, grasp_quality

R = 0.05  # sphere / cylinder radius, metres


def test_two_antipodal_soft_contacts_on_a_sphere_are_force_closure():
    p = np.array([[R, 0, 0], [-R, 0, 0]])
    n_in = -p / R
    q = grasp_quality(p, n_in, rho=R, mu=0.5, soft=True, linf=True)
    assert q.force_closure and q.epsilon_l1 > 0.01
    assert q.epsilon_linf >= q.epsilon_l1 - 1e-12  # the L-inf space contains the L1 space
    assert q.volume_l1 > 0


def test_two_antipodal_point_contacts_cannot_resist_torsion():
    p = np.array([[R, 0, 0], [-R, 0, 0]])
    q = grasp_quality(p, -p / R, rho=R, mu=0.5, soft=False)
    assert q.epsilon_l1 == 0.0 and not q.force_closure  # no torque about the contact axis


def test_two_contacts_on_the_same_side_are_not_force_closure():
    p = np.array([[R, 0.01, 0], [R, -0.01, 0]])
    q = grasp_quality(p, np.array([[-1.0, 0, 0], [-1.0, 0, 0]]), rho=R, mu=0.5, soft=True)
    assert q.epsilon_l1 == 0.0 and not q.force_closure


def test_three_contacts_at_120_degrees_on_a_cylinder():
    a = np.radians([0, 120, 240])
    p = np.stack([R * np.cos(a), R * np.sin(a), np.zeros(3)], axis=1)
    n_in = -p / R
    with_friction = grasp_quality(p, n_in, rho=R, mu=0.5, soft=False, linf=True)
    assert with_friction.force_closure and with_friction.epsilon_linf > 0
    frictionless = grasp_quality(p, n_in, rho=R, mu=0.0, soft=False)
    assert not frictionless.force_closure


def test_more_friction_gives_a_larger_epsilon():
    a = np.radians([0, 120, 240])
    p = np.stack([R * np.cos(a), R * np.sin(a), np.zeros(3)], axis=1)
    lo = grasp_quality(p, -p / R, rho=R, mu=0.3, soft=False).epsilon_l1
    hi = grasp_quality(p, -p / R, rho=R, mu=0.8, soft=False).epsilon_l1
    assert 0 < lo < hi


def test_degenerate_hull_gives_zero_not_a_crash():
    # frictionless contacts all in one plane with parallel normals: wrenches span < 6 dimensions
    p = np.array([[0, 0, R], [0.01, 0, R], [0, 0.01, R], [0.01, 0.01, R]])
    q = grasp_quality(p, np.tile([0, 0, -1.0], (4, 1)), rho=R, mu=0.0, soft=False, linf=True, volume_always=True)
    assert q.epsilon_l1 == 0.0 and q.volume_l1 == 0.0 and q.epsilon_linf == 0.0
    assert grasp_quality(np.zeros((0, 3)), np.zeros((0, 3))).epsilon_l1 == 0.0


def test_wrench_torques_are_scaled_by_rho():
    w1 = contact_wrenches(np.array([[R, 0, 0]]), np.array([[-1.0, 0, 0]]), np.zeros(3), rho=1.0, soft=False)
    w2 = contact_wrenches(np.array([[R, 0, 0]]), np.array([[-1.0, 0, 0]]), np.zeros(3), rho=0.5, soft=False)
    np.testing.assert_allclose(w2[..., 3:], 2 * w1[..., 3:])
    np.testing.assert_allclose(w1[..., :3], w2[..., :3])
    assert w1.shape == (1, 8, 6)
    assert contact_wrenches(np.array([[R, 0, 0]]), np.array([[-1.0, 0, 0]]), np.zeros(3), 1.0).shape == (1, 10, 6)
    np.testing.assert_allclose(np.einsum("cei,i->ce", w1[..., :3], [-1.0, 0, 0]), 1.0)  # unit normal part


@pytest.mark.parametrize("mu", [0.3, 1.0])
def test_epsilon_is_invariant_to_contact_order(mu):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4, 3))
    p = R * d / np.linalg.norm(d, axis=1, keepdims=True)
    a = grasp_quality(p, -p / R, rho=R, mu=mu).epsilon_l1
    b = grasp_quality(p[::-1], -p[::-1] / R, rho=R, mu=mu).epsilon_l1
    assert a == pytest.approx(b, rel=1e-9)


def test_linear_program_agrees_with_the_hull():
    from ngdata.quality import _hull_epsilon_volume, contains_origin

    rng = np.random.default_rng(3)
    verdicts = []
    for _ in range(60):  # the half-space witnesses and the program together agree with the hull
        d = rng.normal(size=(int(rng.integers(2, 5)), 3))
        if rng.uniform() < 1 / 3:  # a third of the cases: all contacts on one side
            d[:, 0] = np.abs(d[:, 0])
        p = R * d / np.linalg.norm(d, axis=1, keepdims=True)
        w = contact_wrenches(p, -p / R, np.zeros(3), R, mu=0.4).reshape(-1, 6)
        verdicts.append(contains_origin(w))
        assert verdicts[-1] == (_hull_epsilon_volume(w)[0] > 1e-12)
        if verdicts[-1]:  # a full-dimensional hull: the joggled one (grasp_quality's) is the same
            exact, joggled = _hull_epsilon_volume(w), _hull_epsilon_volume(w, joggle=True)
            assert joggled[:2] == pytest.approx(exact[:2], rel=1e-7)
    assert 5 < sum(verdicts) < 55  # both verdicts were tested


def test_wrenches_that_average_to_zero_around_the_origin_contain_it():
    from ngdata.quality import contains_origin

    W = np.concatenate([np.eye(6), -np.eye(6)])  # mean exactly 0, the origin strictly inside
    assert contains_origin(W)
    assert not contains_origin(np.concatenate([np.eye(6), -np.eye(6)[:5]]))  # -e6 missing: on the boundary


def test_linf_epsilon_matches_the_exact_minkowski_hull_on_a_small_case():
    from ngdata.quality import _hull_epsilon_volume, linf_epsilon, minkowski_vertices

    a = np.radians([0, 120, 240])
    p = np.stack([R * np.cos(a), R * np.sin(a), np.zeros(3)], axis=1)
    w = contact_wrenches(p, -p / R, np.zeros(3), R, mu=0.6, edges=4, soft=False)
    sets = [np.concatenate([np.zeros((1, 6)), wc]) for wc in w]
    exact = _hull_epsilon_volume(minkowski_vertices(sets))[0]
    approx = linf_epsilon(w)
    assert exact > 0
    assert approx >= exact - 1e-9  # the support-function minimum is never below the true one
    assert approx == pytest.approx(exact, rel=0.02)


def _sq(points, normals, pushing, com=(0, 0, 0), weight=4.0, force=20.0, **kw):
    from ngdata.quality import squeeze_balanced

    pts, nrm = np.array(points, float), np.array(normals, float)
    return squeeze_balanced(pts, nrm, np.array(pushing), np.arange(len(pts)), np.array(com, float), weight, force,
                            **kw)


def test_an_antipodal_pinch_of_a_light_ball_is_squeeze_balanced():
    # opposite squeezes cancel (one finger eases off to carry a weight along the pinch axis);
    # friction 0.8 x 2 x 10-20 N carries a 4 N weight across it
    assert _sq([[0.05, 0, 0], [-0.05, 0, 0]], [[-1, 0, 0], [1, 0, 0]], [True, True])


def test_a_squeeze_from_one_side_only_is_not_balanced():
    # force closure could be argued with a palm, but two fingers pushing the same way push it out
    assert not _sq([[0.05, 0, 0.01], [0.05, 0, -0.01]], [[-1, 0, 0], [-1, 0, 0]], [True, True])


def test_an_unequal_pinch_off_the_normal_line_slips_without_enough_friction():
    # contacts 30 degrees off antipodal: fine at mu 0.8, slips at mu 0.2 (tan 30 deg = 0.58)
    a = np.radians(30)
    pts = [[0.05, 0, 0], [-0.05 * np.cos(a), 0.05 * np.sin(a), 0]]
    nrm = [[-1, 0, 0], [np.cos(a), -np.sin(a), 0]]
    assert _sq(pts, nrm, [True, True], weight=0.1, mu=0.8)
    assert not _sq(pts, nrm, [True, True], weight=0.1, mu=0.2)


def test_a_weak_squeeze_drops_a_heavy_object_and_a_palm_reacts_to_a_finger():
    pts, nrm = [[0.05, 0, 0], [-0.05, 0, 0]], [[-1, 0, 0], [1, 0, 0]]
    assert not _sq(pts, nrm, [True, True], weight=40.0, force=20.0)  # 2 x 0.8 x 20 N = 32 N < 40 N
    # a finger pressing the object against a (fixed) palm: the palm takes whatever normal force it needs
    assert _sq(pts, nrm, [True, False], weight=4.0)
    # half the squeeze at least: one finger cannot ease off to let the other push it out
    assert not _sq([[0.05, 0, 0], [-0.05, 0, 0], [0, 0.05, 0]], [[-1, 0, 0], [1, 0, 0], [0, -1, 0]],
                   [True, True, True], weight=0.1, mu=0.2)  # 2 x 0.2 x 20 N < 10 N


def test_cross3_is_numpys_cross():
    from ngdata.quality import cross3

    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(7, 1, 3)), rng.normal(size=(7, 5, 3))
    assert np.array_equal(cross3(a, b), np.cross(a, b))
    assert np.array_equal(cross3(a[:, 0], b[:, 0]), np.cross(a[:, 0], b[:, 0]))
    assert np.allclose(cross3(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])), [0, 0, 1])


def test_epsilon_upper_bound_is_never_below_epsilon_and_often_tight():
    from ngdata.quality import epsilon_upper_bound

    rng = np.random.default_rng(5)
    ratios = []
    for _ in range(40):
        d = rng.normal(size=(int(rng.integers(3, 8)), 3))
        p = R * d / np.linalg.norm(d, axis=1, keepdims=True)
        q = grasp_quality(p, -p / R, rho=R, mu=0.5)
        bound = epsilon_upper_bound(p, -p / R, rho=R, mu=0.5)
        if q.epsilon_l1 == 0:
            assert bound >= 0
            continue
        ratios.append(bound / q.epsilon_l1)
    assert len(ratios) > 20 and min(ratios) >= 1 - 1e-7  # an upper bound (the hull's rounding aside)
    assert np.median(ratios) < 1.1  # the facet search ends at or near the closest facet
    same_side = np.abs(rng.normal(size=(4, 3))) * [1, 0.2, 0.2]
    p = R * same_side / np.linalg.norm(same_side, axis=1, keepdims=True)
    assert epsilon_upper_bound(p, -p / R, rho=R, mu=0.3) == 0.0  # not force closure: a half-space holds all
