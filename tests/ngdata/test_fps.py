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


# --- farthest_point_sampling: the pure array FPS (replaces fpsample.fps_sampling) ---------------

from ngdata.fps import farthest_point_sampling  # noqa: E402


def _fps_cases():
    """(points float32 (N, D), k, start): the project's shapes (grasp translations, a few hundred to
    a few thousand, k up to ~60; 16384 surface points, k = 2048) and others, with and without ties."""
    rng = np.random.default_rng(7)
    cases = [(rng.normal(size=(n, 3)) * 0.1, k, s) for n, k, s in
             [(1, 1, 0), (2, 2, 1), (37, 37, 5), (300, 60, 0), (1200, 60, 17), (4000, 64, 3999)]]
    cases.append((rng.uniform(-0.05, 0.05, size=(16384, 3)), 2048, 0))  # object_point_set's sizes
    cases += [(rng.uniform(size=(500, d)), 40, 123) for d in (1, 2, 4, 7)]
    cases.append((rng.uniform(size=(800, 3)) * 1e3 + 1e4, 50, 2))  # large offsets: float32 rounding matters
    grid = rng.integers(0, 3, size=(400, 3)) * 0.5  # 27 distinct points, many exact ties
    cases += [(grid, 27, 0), (grid, 27, 399), (grid, 10, 200)]
    return [(np.asarray(p, np.float32), k, s) for p, k, s in cases]


def test_fps_matches_fpsample_index_for_index():
    fpsample = pytest.importorskip("fpsample")
    for pts, k, start in _fps_cases():
        ref = np.asarray(fpsample.fps_sampling(pts, k, start_idx=start), np.int64)
        ours = farthest_point_sampling(pts, k, start=start)
        assert ours.dtype == np.int64 and ours.shape == (k,)
        np.testing.assert_array_equal(ours, ref, err_msg=f"N={len(pts)} D={pts.shape[1]} k={k} start={start}")


def test_fps_matches_fpsample_on_random_sets_until_fpsample_repeats():
    """A seeded sweep (N 1..3000, D 1..4, k up to 64, any start; continuous, gridded with many exact
    ties, tiny and huge scales): identical, except after fpsample's first repeated index."""
    fpsample = pytest.importorskip("fpsample")
    rng = np.random.default_rng(11)
    repeats = 0
    for trial in range(80):
        n, d = int(rng.integers(1, 3001)), int(rng.integers(1, 5))
        k, start = int(rng.integers(1, min(n, 64) + 1)), int(rng.integers(0, n))
        if trial % 3 == 0:
            pts = rng.integers(0, 3, size=(n, d)) * 0.5  # at most 3**d distinct points
        else:
            pts = rng.normal(size=(n, d)) * 10.0 ** rng.integers(-4, 5)
        pts = pts.astype(np.float32)
        ref = np.asarray(fpsample.fps_sampling(pts, k, start_idx=start), np.int64)
        ours = farthest_point_sampling(pts, k, start=start)
        assert len(set(ours.tolist())) == k
        first_repeat = next((i for i in range(k) if ref[i] in ref[:i]), k)
        repeats += first_repeat < k
        np.testing.assert_array_equal(ours[:first_repeat], ref[:first_repeat], err_msg=f"trial {trial}")
    assert repeats  # the sweep does reach the case where the two differ


def test_fps_matches_fpsample_on_float64_input_and_through_the_selection():
    fpsample = pytest.importorskip("fpsample")
    t = np.random.default_rng(3).normal(size=(900, 3)) * 0.07  # float64, cast to float32 inside
    ref = fpsample.fps_sampling(np.ascontiguousarray(t, np.float32), 60, start_idx=11)
    np.testing.assert_array_equal(farthest_point_sampling(t, 60, start=11), ref)
    idx = farthest_point_selection(_poses(t), np.zeros((900, 1)), 60, metric="position", start=11)
    np.testing.assert_array_equal(idx, ref)


# |b|^2 and |c|^2 are equal in float32 (x, y, z summed in order) but not in float64, where b is
# farther; on the line, four points are at distance 1 from the start (and two pairs coincide)
_TIE_B = [0.8623949885368347, 0.770613431930542, 0.6384456157684326]
_TIE_C = [0.8623949289321899, 0.770613431930542, 0.6384456753730774]
_TIES = np.array([[0.0, 0.0, 0.0], _TIE_B, _TIE_C], np.float32)
_LINE = np.array([[0.0], [1.0], [-1.0], [1.0], [-1.0]], np.float32)  # 3 distinct points


def test_fps_float32_ties_go_to_the_last_index():
    assert (_TIES[1].astype(float) ** 2).sum() > (_TIES[2].astype(float) ** 2).sum()
    assert list(farthest_point_sampling(_TIES, 2)) == [0, 2]  # the float32 tie, to the last index
    assert list(farthest_point_sampling(_LINE, 3)) == [0, 4, 3]


def test_fps_duplicates_give_distinct_indices():
    """With k above the number of distinct points, once every point is at a pick, the last index
    not yet picked comes next (fpsample repeats N - 1 there: the test below)."""
    assert list(farthest_point_sampling(_LINE, 5)) == [0, 4, 3, 2, 1]
    assert list(farthest_point_sampling(np.zeros((4, 3)), 4, start=1)) == [1, 3, 2, 0]


def test_fps_ties_and_duplicates_against_fpsample():
    fpsample = pytest.importorskip("fpsample")
    assert list(fpsample.fps_sampling(_TIES, 2, start_idx=0)) == [0, 2]
    assert list(fpsample.fps_sampling(_LINE, 3, start_idx=0)) == [0, 4, 3]
    # the one difference: fpsample repeats index N - 1 once the three distinct points are picked
    ref = fpsample.fps_sampling(_LINE, 5, start_idx=0)
    assert list(ref) == [0, 4, 3, 4, 4]
    np.testing.assert_array_equal(farthest_point_sampling(_LINE, 5)[:3], ref[:3])  # same until then


def test_fps_k_equal_n_is_a_permutation_and_small_k():
    pts = np.random.default_rng(0).normal(size=(50, 3))
    assert sorted(farthest_point_sampling(pts, 50, start=9)) == list(range(50))
    assert list(farthest_point_sampling(pts, 1, start=9)) == [9]
    empty = farthest_point_sampling(pts, 0)
    assert empty.dtype == np.int64 and empty.shape == (0,)
    assert farthest_point_sampling(np.zeros((0, 3)), 0).shape == (0,)
    assert farthest_point_sampling(pts, np.int32(2), start=np.int64(3))[0] == 3  # numpy integers


def test_fps_picks_the_farther_end_of_a_line():
    t = np.zeros((11, 3))
    t[:, 0] = np.linspace(0, 1, 11)
    assert list(farthest_point_sampling(t, 3, start=4)) == [4, 10, 0]


@pytest.mark.parametrize("points, k, start, match", [
    (np.zeros((5, 3)), 6, 0, "k must be in"),
    (np.zeros((5, 3)), -1, 0, "k must be in"),
    (np.zeros((5, 3)), 2.0, 0, "k must be an integer"),
    (np.zeros((5, 3)), True, 0, "k must be an integer"),
    (np.zeros((5, 3)), 2, 5, "start must be in"),
    (np.zeros((5, 3)), 2, -1, "start must be in"),
    (np.zeros((5, 3)), 2, "0", "start must be an integer"),
    (np.zeros((0, 3)), 1, 0, "k must be in"),
    (np.zeros(5), 1, 0, "points must be an"),
    (np.zeros((5, 0)), 1, 0, "points must be an"),
    (np.zeros((2, 2, 3)), 1, 0, "points must be an"),
    (np.array([["a", "b"]]), 1, 0, "points must be a real numeric"),
    (np.array([[0.0, 1.0], [np.nan, 0.0]]), 1, 0, "points must be finite"),
    (np.array([[0.0, 1.0], [1e300, 0.0]]), 1, 0, "points must be finite"),  # inf as float32
])
def test_fps_bad_inputs_name_the_argument(points, k, start, match):
    with pytest.raises(ValueError, match=match):
        farthest_point_sampling(points, k, start=start)
