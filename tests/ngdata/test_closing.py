import numpy as np
import pytest

from ngdata.closing import NO_STEP, FingerSet, step_bounds_numpy
from ngdata.hands import load_hand
from ngdata.sampler import SamplerSettings, _palm_to_base, approach, auto_grasp, candidate_poses
from ngdata.sdfgrid import SDFGrid

from .test_sampler import _toy_hand, box_object


@pytest.fixture(scope="module")
def human_batch():
    """The human hand's first approach of 24 candidates on a box: frames, pre-shapes, grid."""
    obj = box_object([0.06, 0.16, 0.2])
    s = SamplerSettings()
    hand = load_hand("human", surface_points=s.approach_points, hull_vertices=True)
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=s.grid_spacing_m)
    rng = np.random.default_rng(4)
    R, aim, q = candidate_poses(obj, hand, 24, rng, s)
    c, status = approach(grid, hand, R, aim, q, obj.max_radius_m, s, rng)
    ok = np.flatnonzero(status == 0)
    return hand, grid, _palm_to_base(hand, R[ok], c[ok]), q[ok], s


def _random_closing(hand, fs, q_pre, rng):
    """Joint vectors with every closing joint moved a random share of its range."""
    closing = fs.masks.any(axis=0)
    t = rng.uniform(0, 1, q_pre.shape) * closing
    return np.clip(q_pre + t * (hand.upper - q_pre), hand.lower, hand.upper)


def test_step_bounds_kernel_matches_the_numpy_reference(human_batch):
    hand, grid, T_base, q_pre, s = human_batch
    fs = FingerSet(hand, [f.name for f in hand.spec.fingers])
    rng = np.random.default_rng(0)
    q = _random_closing(hand, fs, q_pre, rng)
    T = (T_base[:, None] @ hand.tree.link_transforms(q)).astype(np.float32)
    active = rng.uniform(size=(len(q), hand.dof)) < 0.7
    active &= fs.masks.any(axis=0)
    active[0] = False  # a row whose fingers are all done
    bound = fs.lever_bounds((T_base[:, None] @ hand.tree.link_transforms(q_pre)).astype(np.float32))
    link_d, step = fs.step_bounds(grid, T, active, bound, s.contact_tol_m)
    link_ref, step_ref = step_bounds_numpy(grid, fs, T, active, s.contact_tol_m)
    assert link_d.shape == (len(q), len(fs.link_starts)) and step.shape == (len(q), len(hand.spec.fingers))
    np.testing.assert_allclose(link_d, link_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(step, step_ref, rtol=1e-4, atol=1e-6)  # the skipped samples never mattered
    assert (step[0] == NO_STEP).all() and (link_d[0] == NO_STEP).all()
    assert (step[1:] < NO_STEP).any()


def test_lever_bound_is_at_least_every_samples_speed(human_batch):
    """Closing joints move, the bound from the pre-shape's frames stays above the true speed."""
    hand, _, T_base, q_pre, _ = human_batch
    fs = FingerSet(hand, [f.name for f in hand.spec.fingers])
    bound = fs.lever_bounds(T_base[:, None] @ hand.tree.link_transforms(q_pre))
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = _random_closing(hand, fs, q_pre, rng)
        # numerically: how far each sample moves for a small step of every closing joint together
        eps = 1e-5
        p0 = hand.pose(T_base, q).points
        p1 = hand.pose(T_base, q + eps * fs.rate).points
        moved = np.linalg.norm(p1 - p0, axis=-1) / eps  # (b, N) all hand samples
        on = np.isin(hand.surface_link_ids, np.unique(fs.point_link))
        # the finger set's samples are the hand's samples of the finger links, in link order
        order = np.concatenate([np.flatnonzero(hand.surface_link_ids == lk) for lk in
                                fs.point_link[fs.link_starts]])
        assert on.sum() == fs.n
        assert (moved[:, order] <= bound + 1e-6).all()
        assert (moved[:, order] > 0.3 * bound).mean() > 0.5  # and not uselessly loose


def test_auto_grasp_kernels_match_the_numpy_reference(human_batch):
    hand, grid, T_base, q_pre, s = human_batch
    q = auto_grasp(grid, hand, T_base, q_pre, s)
    q_ref = auto_grasp(grid, hand, T_base, q_pre, s, use_numpy=True)
    np.testing.assert_allclose(q, q_ref, atol=1e-4)
    assert (np.abs(q - q_pre[None]).max(axis=(0, 2)) > 0.05).all()  # every candidate closed


def test_toy_finger_step_is_bounded_by_the_clearance():
    """The two-link finger below an obstacle: the step is clearance / speed of the fastest near sample."""
    hand = _toy_hand()
    obj = box_object([0.03, 0.05, 0.01], centre=(0.035, 0.0, 0.018))
    grid = SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=0.001)
    fs = FingerSet(hand, ["f"])
    T = hand.tree.link_transforms(np.zeros((1, 2))).astype(np.float32)
    bound = fs.lever_bounds(T)
    link_d, step = fs.step_bounds(grid, T, np.ones((1, 2), bool), bound, 0.001)
    # the proximal bar's top face is 8 mm below the obstacle (bar 1 cm thick, obstacle from 13 mm)
    assert link_d[0, 0] == pytest.approx(0.008, abs=0.0015)
    # a safe step: no sample moves further than its clearance
    q1 = step[0, 0] * fs.rate
    d1 = obj.signed_distance(hand.pose(np.eye(4), q1).points[0])
    assert d1.min() > 0
    assert step[0, 0] > 0.05  # and not a crawl
