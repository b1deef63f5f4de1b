import numpy as np
import pytest

from ngdata.fps import farthest_point_selection, rotation_angle


def _poses(t):
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, 3] = t
    return T


@pytest.mark.parametrize("metric", ["position", "pose"])
def test_picks_the_extremes_of_a_line_first(metric):
    t = np.zeros((11, 3))
    t[:, 0] = np.linspace(0, 1, 11)
    idx = farthest_point_selection(_poses(t), np.zeros((11, 1)), 3, metric=metric)
    assert list(idx) == [0, 10, 5]


def test_k_larger_than_n_returns_all_once():
    idx = farthest_point_selection(_poses(np.random.default_rng(0).normal(size=(5, 3))), np.zeros((5, 2)), 9)
    assert sorted(idx) == list(range(5))


def test_rotation_and_joints_separate_coincident_positions():
    T = np.tile(np.eye(4), (3, 1, 1))
    c, s = np.cos(np.pi / 2), np.sin(np.pi / 2)
    T[1, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    q = np.array([[0.0], [0.0], [1.0]])
    idx = farthest_point_selection(T, q, 3, metric="pose", w_rot=1.0, w_joint=0.0)
    assert idx[1] == 1  # same position, the rotated one is farthest
    assert rotation_angle(T[1:2, :3, :3], np.eye(3))[0] == pytest.approx(np.pi / 2)


def test_unknown_metric():
    with pytest.raises(ValueError, match="metric"):
        farthest_point_selection(_poses(np.zeros((2, 3))), np.zeros((2, 1)), 1, metric="chamfer")


@pytest.mark.parametrize("metric", ["position", "pose"])
def test_preferred_grasps_are_picked_first_then_the_rest_farthest_first(metric):
    t = np.zeros((11, 3))
    t[:, 0] = np.linspace(0, 1, 11)
    preferred = np.zeros(11, bool)
    preferred[[3, 4, 6]] = True
    idx = farthest_point_selection(_poses(t), np.zeros((11, 1)), 5, metric=metric, preferred=preferred)
    assert list(idx[:3]) == [3, 6, 4]  # among the preferred: start at the first, then farthest
    assert list(idx[3:]) == [10, 0]  # then the rest, farthest from everything picked
    with pytest.raises(ValueError, match="preferred has shape"):
        farthest_point_selection(_poses(t), np.zeros((11, 1)), 3, preferred=np.ones(4, bool))


def test_tiers_are_exhausted_in_order_each_farthest_first():
    t = np.zeros((11, 3))
    t[:, 0] = np.linspace(0, 1, 11)
    tier = np.full(11, 2)
    tier[[5, 7]] = 0  # the best tier
    tier[[0, 1, 9]] = 1
    idx = farthest_point_selection(_poses(t), np.zeros((11, 1)), 7, preferred=tier)
    assert list(idx[:2]) == [5, 7]
    assert list(idx[2:5]) == [0, 9, 1]  # tier 1: farthest from {5, 7} first (0), then 9, then 1
    assert set(idx[5:]) <= set(np.flatnonzero(tier == 2)) and idx[5] in (2, 3)  # farthest of the rest
    assert len(set(idx)) == 7
