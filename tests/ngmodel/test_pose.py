import numpy as np
import pytest
import torch
import trimesh

from ngmodel.errors import NgModelError
from ngmodel.pose import (
    PoseConf,
    check_cloud,
    estimate_baseline,
    euler_grid,
    pose_errors,
    rotvec_to_matrix,
    twin_flips,
    typical_code,
)

HALF = torch.tensor([0.04, 0.03, 0.08])  # a 8 x 6 x 16 cm box, metres


class BoxSDF(torch.nn.Module):
    """Stands in for a trained decoder: the exact SDF of the box (normalised units) on both outputs."""

    def __init__(self, scale):
        super().__init__()
        self.scale = scale
        self.dummy = torch.nn.Parameter(torch.zeros(1))

    def forward(self, z, xyz):
        q = (xyz * self.scale).abs() - HALF
        d = q.clamp_min(0).norm(dim=-1) + q.max(-1).values.clamp_max(0)
        d = d / self.scale + 0 * self.dummy
        return torch.stack([d, d], -1)


def test_rotvec_and_grid():
    w = torch.tensor([[0.0, 0.0, np.pi / 2], [0.0, 0.0, 0.0]])
    R = rotvec_to_matrix(w)
    assert torch.allclose(R[0], torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), atol=1e-6)
    assert torch.allclose(R[1], torch.eye(3))
    g = euler_grid(45.0)
    assert g.shape == (8 * 5 * 8, 3, 3) and np.allclose(np.linalg.det(g), 1)


def test_baseline_recovers_a_known_box_pose_from_a_noiseless_partial_cloud():
    from scipy.spatial.transform import Rotation

    from ngdata.views import render_partial

    box = trimesh.creation.box(extents=(2 * HALF).numpy())
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T_true[:3, 3] = [0.05, -0.02, 0.08]  # standing on the table
    cloud = render_partial(box, T_true, depth_noise_m=0.0, size=96)
    scale = 0.2
    est = estimate_baseline(BoxSDF(scale), torch.zeros(4), cloud.points, np.zeros(3), scale, np.zeros(3), 0.1,
                            PoseConf(iterations=150, bf16=False, threshold=0.005), np.random.default_rng(0))
    pts = np.asarray(box.sample(2000, seed=0))
    err = pose_errors(est.T_world_object, T_true, pts, np.zeros(3))
    assert err["adds_mm"] < 3.0, err  # symmetric box: ADD-S, not the rotation angle
    assert err["translation_mm"] < 5.0, err
    assert est.accepted


class CappedBoxSDF(BoxSDF):
    """The box with a ball on its +z end: turning it about x or y moves the ball, about z does not."""

    def forward(self, z, xyz):
        box = super().forward(z, xyz)[..., 0]
        ball = ((xyz * self.scale) - torch.tensor([0.0, 0.0, 0.08])).norm(dim=-1) - 0.03
        d = torch.minimum(box, ball / self.scale)
        return torch.stack([d, d], -1)


def test_twin_flips_turn_half_way_about_the_axes_through_the_centre():
    c = np.array([0.01, -0.02, 0.03])
    F = twin_flips(np.eye(3), c)
    for k in range(3):
        assert np.allclose(F[k] @ F[k], np.eye(4))  # a half turn is its own inverse
        assert np.isclose(np.linalg.det(F[k][:3, :3]), 1.0)
        assert np.allclose(F[k][:3, :3] @ c + F[k][:3, 3], c)  # the centre stays put
        assert np.isclose(np.trace(F[k][:3, :3]), -1.0)  # 180 degrees
        assert np.isclose(F[k][k, k], 1.0)  # about axis k


@pytest.mark.parametrize("sdf, kept", [(BoxSDF, 4), (CappedBoxSDF, 2)])
def test_baseline_keeps_only_the_twins_the_view_cannot_tell_apart(sdf, kept):
    from scipy.spatial.transform import Rotation

    from ngdata.views import render_partial

    box = trimesh.creation.box(extents=(2 * HALF).numpy())
    if sdf is CappedBoxSDF:
        ball = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
        ball.apply_translation([0, 0, 0.08])
        box = trimesh.util.concatenate([box, ball])
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T_true[:3, 3] = [0.05, -0.02, 0.08]  # standing on the table, the ball (if any) on top
    cloud = render_partial(box, T_true, depth_noise_m=0.0, size=96)
    scale = 0.2
    est = estimate_baseline(sdf(scale), torch.zeros(4), cloud.points, np.zeros(3), scale, np.zeros(3), 0.12,
                            PoseConf(iterations=150, bf16=False, threshold=0.005), np.random.default_rng(0))
    assert len(est.alternatives) == kept, [f for _, f in est.alternatives]
    assert np.allclose(est.alternatives[0][0], est.T_world_object) and est.alternatives[0][1] == est.objective
    fs = [f for _, f in est.alternatives]
    assert fs == sorted(fs)  # best first
    assert len(est.alternatives) + len(est.fallbacks) == 4  # the estimate and its three twins
    assert all(f > 1.5 * fs[0] for _, f in est.fallbacks)  # beyond twin_tolerance
    pts = np.asarray(box.sample(2000, seed=0))
    for T, _ in est.alternatives:  # every kept twin is a pose of the shape that fits the cloud
        assert pose_errors(T, T_true, pts, np.zeros(3))["adds_mm"] < 3.0


class LeakySDF(BoxSDF):
    """The box's SDF shifted by each code's first entry: codes disagree about the object."""

    def forward(self, z, xyz):
        d = super().forward(z, xyz) + z[:, None, :1]
        return d


def test_typical_code_is_the_one_nearest_the_median_shape():
    codes = torch.tensor([[0.0], [0.012], [-0.01], [0.5], [0.02]])  # median shift 0.012; one code far off
    probe = np.random.default_rng(0).normal(0.0, 0.05, (300, 3))
    assert typical_code(LeakySDF(0.2), codes, probe, np.zeros(3), 0.2, bf16=False, chunk=2) == 1


def test_first_reachable_takes_a_twin_only_when_the_best_leaves_no_grasp():
    from ngmodel.downstream import first_reachable

    hyps = [np.eye(4) * k for k in (1, 2, 3)]
    assert first_reachable(hyps, lambda T: 7) == (0, 7)
    assert first_reachable(hyps, lambda T: 5 if T[0, 0] == 3 else None) == (2, 5)
    assert first_reachable(hyps, lambda T: None) == (0, None)


def test_fallback_twins_are_tried_only_when_no_kept_hypothesis_leaves_a_grasp():
    from ngmodel.downstream import reachable_hypothesis

    kept, fallbacks = [np.eye(4) * k for k in (1, 2)], [np.eye(4) * k for k in (3, 4)]
    settled = []

    def settle(poses, stream):
        settled.append(stream)
        return [T + 10 for T in poses]  # the finishing steps move every pose

    hyps, h, g, n = reachable_hypothesis(kept, fallbacks, lambda T: 1 if T[0, 0] == 12 else None, settle)
    assert (h, g, len(hyps), n, settled) == (1, 1, 2, 2, [3])  # a kept twin suffices: fallbacks untouched
    settled.clear()
    hyps, h, g, n = reachable_hypothesis(kept, fallbacks, lambda T: 9 if T[0, 0] == 14 else None, settle)
    assert (h, g, len(hyps), n, settled) == (3, 9, 4, 2, [3, 4]) and hyps[h][0, 0] == 14
    hyps, h, g, n = reachable_hypothesis(kept, [], lambda T: 9 if T[0, 0] == 4 else None)  # fallback off
    assert (h, g, len(hyps), n) == (0, None, 2, 2)
    hyps, h, g, n = reachable_hypothesis(kept, fallbacks, lambda T: None)
    assert (h, g, len(hyps), n) == (0, None, 4, 2)


def test_bad_clouds_are_named():
    with pytest.raises(NgModelError, match="at least 30"):
        check_cloud(np.zeros((5, 3)), 0.1)
    with pytest.raises(NgModelError, match="wrong units"):
        check_cloud(np.random.default_rng(0).normal(size=(100, 3)) * 100, 0.1)  # centimetres, not metres
    with pytest.raises(NgModelError, match="expected \\(N, 3\\)"):
        check_cloud(np.zeros((100, 2)), 0.1)


def test_pose_errors_of_known_offsets():
    pts = np.random.default_rng(0).normal(size=(500, 3)) * 0.05
    T = np.eye(4)
    T2 = np.eye(4)
    T2[:3, 3] = [0.01, 0, 0]
    e = pose_errors(T2, T, pts, np.zeros(3))
    assert abs(e["translation_mm"] - 10) < 1e-9 and abs(e["add_mm"] - 10) < 1e-9 and e["rotation_deg"] == 0


def test_contact_points_are_matched_and_refinement_keeps_improving_a_perturbed_pose():
    from ngdata.views import render_partial
    from ngmodel.pose import PoseEstimate, contact_points_world, match_contacts, refine_with_contact

    box = trimesh.creation.box(extents=(2 * HALF).numpy())
    T_true = np.eye(4)
    T_true[:3, 3] = [0.0, 0.0, 0.08]
    cloud = render_partial(box, T_true, depth_noise_m=0.0, size=96)
    pts = np.asarray(box.vertices, float)  # 8 corners as the "object points"
    phi = np.array([1.0, 0.9, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    c = contact_points_world(phi, pts, T_true, PoseConf(contact_points=4, contact_min_phi=0.3))
    assert len(c) == 2  # only the two corners with phi >= 0.3
    matched = match_contacts(c, cloud.points, 0.03)
    assert len(matched) <= 2 and all(np.linalg.norm(cloud.points - m, axis=1).min() == 0 for m in matched)
    T0 = T_true.copy()
    T0[:3, 3] += [0.01, -0.008, 0.0]  # a 13 mm error
    start = PoseEstimate(T0, 1.0, 1, False)
    surf = np.asarray(box.sample(2000, seed=0))
    before = pose_errors(T0, T_true, surf, np.zeros(3))["adds_mm"]
    out = refine_with_contact(BoxSDF(0.2), torch.zeros(4), cloud.points, matched, start, np.zeros(3), 0.2, 0.1,
                              PoseConf(contact_iterations=100, bf16=False))
    after = pose_errors(out.T_world_object, T_true, surf, np.zeros(3))["adds_mm"]
    assert after < 0.5 * before, (before, after)


class OffsetHandSDF(BoxSDF):
    """Object channel: the box. Hand channel: the box 3 cm further along x, a hand that lies."""

    def forward(self, z, xyz):
        obj = super().forward(z, xyz)[..., 0]
        hand = super().forward(z, xyz - torch.tensor([0.03, 0.0, 0.0]) / self.scale)[..., 0]
        return torch.stack([obj, hand], -1)


def test_the_contact_guard_keeps_the_start_pose_when_the_hand_term_ruins_the_object_fit():
    from ngdata.views import render_partial
    from ngmodel.pose import PoseEstimate, refine_with_contact

    box = trimesh.creation.box(extents=(2 * HALF).numpy())
    T_true = np.eye(4)
    T_true[:3, 3] = [0.0, 0.0, 0.08]
    cloud = render_partial(box, T_true, depth_noise_m=0.0, size=96)
    matched = cloud.points[np.argsort(cloud.points[:, 0])[:40]]  # "contacts" on the box's -x side
    start = PoseEstimate(T_true.copy(), 1.0, 1, True)
    surf = np.asarray(box.sample(2000, seed=0))
    args = (OffsetHandSDF(0.2), torch.zeros(4), cloud.points, matched, start, np.zeros(3), 0.2, 0.1)
    free = refine_with_contact(*args, PoseConf(contact_iterations=100, bf16=False, contact_weight=5.0, contact_guard=0))
    assert free.contact_kept and pose_errors(free.T_world_object, T_true, surf, np.zeros(3))["adds_mm"] > 3.0
    guarded = refine_with_contact(*args, PoseConf(contact_iterations=100, bf16=False, contact_weight=5.0))
    assert not guarded.contact_kept and np.allclose(guarded.T_world_object, T_true)


def test_an_estimate_is_set_down_on_the_table_keeping_its_rotation_and_xy():
    from scipy.spatial.transform import Rotation

    from ngmodel.pose import rest_on_table

    box = trimesh.creation.box((0.10, 0.06, 0.04)).vertices  # corners, object frame
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix()
    T[:3, 3] = [0.40, -0.10, -0.007]  # sunk 7 mm below where it would touch
    out = rest_on_table(T, box)
    lowest = (box @ out[:3, :3].T + out[:3, 3])[:, 2].min()
    assert abs(lowest) < 1e-12  # touches z = 0
    assert np.allclose(out[:3, :3], T[:3, :3]) and np.allclose(out[:2, 3], T[:2, 3])
    up = rest_on_table(out, box, table_z_m=0.75)  # a floating estimate comes down, a table elsewhere
    assert abs((box @ up[:3, :3].T + up[:3, 3])[:, 2].min() - 0.75) < 1e-12


def test_a_planar_contact_refinement_moves_the_object_only_along_the_table():
    from scipy.spatial.transform import Rotation

    from ngdata.views import render_partial
    from ngmodel.pose import PoseEstimate, planar_pose, refine_with_contact

    # the pose map itself: a yaw of theta and a shift d move every object point as a world motion would
    R0 = torch.as_tensor(Rotation.from_euler("xyz", [0.2, -0.1, 0.7]).as_matrix(), dtype=torch.float32)[None]
    u0 = torch.tensor([[0.01, -0.02, 0.03]])
    R, u = planar_pose(R0, u0, torch.tensor([[0.3, 0.02, -0.01]]))
    x_w = torch.randn(5, 3) * 0.05  # centred world points
    rz = torch.as_tensor(Rotation.from_euler("z", 0.3).as_matrix(), dtype=torch.float32)
    moved = x_w @ rz.T + torch.tensor([0.02, -0.01, 0.0])
    assert torch.allclose(moved @ R[0].T + u[0], x_w @ R0[0].T + u0[0], atol=1e-6)
    # refined on the table: the start's tilt and height stay, the error along the table shrinks
    box = trimesh.creation.box(extents=(2 * HALF).numpy())
    T_true = np.eye(4)
    T_true[:3, 3] = [0.0, 0.0, 0.08]
    cloud = render_partial(box, T_true, depth_noise_m=0.0, size=96)
    T0 = T_true.copy()
    T0[:3, :3] = Rotation.from_euler("x", 0.05).as_matrix()  # tilted 3 degrees
    T0[:3, 3] += [0.01, -0.008, 0.0]
    start = PoseEstimate(T0, 1.0, 1, False)
    out = refine_with_contact(BoxSDF(0.2), torch.zeros(4), cloud.points, np.zeros((0, 3)), start, np.zeros(3), 0.2,
                              0.1, PoseConf(contact_iterations=100, bf16=False, contact_planar=True, contact_guard=0))
    T = out.T_world_object
    up_o = lambda M: M[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # noqa: E731  the world's vertical, object frame
    assert np.allclose(up_o(T), up_o(T0), atol=1e-6)
    centre = lambda M: M[:3, 3]  # noqa: E731  the box's centre is its frame's origin
    assert abs(centre(T)[2] - centre(T0)[2]) < 1e-6
    assert np.linalg.norm(centre(T)[:2] - T_true[:2, 3]) < 0.5 * np.linalg.norm(centre(T0)[:2] - T_true[:2, 3])


def test_a_tilted_estimate_snaps_to_the_nearest_resting_orientation_about_its_centre():
    from scipy.spatial.transform import Rotation

    from ngdata.pick import stable_poses
    from ngmodel.pose import snap_to_rest

    mesh = trimesh.creation.box((0.21, 0.16, 0.07))  # a cracker box: it rests on a face
    rests = stable_poses(mesh, n=6)[:, :3, :3]
    centre = np.array([0.01, -0.02, 0.005])  # any point of the object frame
    yaw = Rotation.from_euler("z", 0.7).as_matrix()
    truth = yaw @ rests[1]  # the second resting face, turned about the vertical
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xy", [0.25, -0.15]).as_matrix() @ truth  # tilted by ~17 degrees
    T[:3, 3] = [0.40, -0.10, 0.05]
    out = snap_to_rest(T, rests, centre)

    def angle(A, B):
        return np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1))

    about_z = out[:3, :3] @ rests[1].T  # on the same face, turned only about the vertical
    assert np.allclose(about_z[2], [0, 0, 1], atol=1e-9) and np.allclose(about_z[:, 2], [0, 0, 1], atol=1e-9)
    assert angle(out[:3, :3], truth) < 0.03  # its yaw within 2 degrees of the truth's
    assert angle(out[:3, :3], T[:3, :3]) <= angle(truth, T[:3, :3]) + 1e-9  # and the nearest such pose
    assert np.allclose(out[:3, :3] @ centre + out[:3, 3], T[:3, :3] @ centre + T[:3, 3])  # centre kept
    level = np.eye(4)
    level[:3, :3] = truth
    assert np.allclose(snap_to_rest(level, rests, centre), level)  # a resting pose stays as it is


def _lying_box_scene(slide_m=0.0, sink_m=0.0):
    """A box lying on the table, its noiseless single view, and a scene of the table and camera."""
    from scipy.spatial.transform import Rotation

    from ngdata.views import render_partial
    from ngmodel.pose import Scene

    box = trimesh.creation.box(extents=(2 * HALF).numpy())
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_euler("yz", [90, 40], degrees=True).as_matrix()  # long axis along the table
    T_true[:3, 3] = [0.02, 0.01, float(HALF[0])]  # resting on its 6 x 16 cm face
    cloud = render_partial(box, T_true, depth_noise_m=0.0, size=96)
    eye = -cloud.extrinsics[:3, :3].T @ cloud.extrinsics[:3, 3]
    surface = np.asarray(box.sample(1500, seed=1))
    return box, T_true, cloud, Scene(surface, table_z_m=0.0, eye_m=eye)


def test_scene_terms_vanish_at_the_truth_and_catch_a_slid_or_sunk_pose():
    from ngmodel.pose import _from_T, _objective

    box, T_true, cloud, scene = _lying_box_scene()
    conf = PoseConf(bf16=False)
    cen = cloud.points.mean(0)
    obj = _objective(BoxSDF(0.2), torch.zeros(4), np.zeros(3), 0.2, conf, scene, cloud.points, cen)

    def terms(T):
        R, u = _from_T(T, cen)
        return float(obj.scene.penalty(torch.as_tensor(R[None], dtype=torch.float32),
                                       torch.as_tensor(u[None], dtype=torch.float32))[0])

    assert terms(T_true) < 1e-3  # the lowest sampled point is on the table; every ray is seen
    slid = T_true.copy()
    slid[:3, 3] += T_true[:3, 2] * 0.04  # 4 cm along the long axis: part of the box leaves the silhouette
    assert terms(slid) > 0.01
    sunk = T_true.copy()
    sunk[2, 3] -= 0.01  # 1 cm into the table: the table term alone is 0.01 m / 0.2 m
    obj.scene.w_sil = 0.0
    assert abs(terms(sunk) - 0.05) < 2e-3


def test_rest_grid_turns_each_resting_orientation_about_the_vertical():
    from scipy.spatial.transform import Rotation

    from ngmodel.pose import rest_grid

    rests = Rotation.random(2, random_state=0).as_matrix()
    grid = rest_grid(rests, 90.0)
    assert grid.shape == (8, 3, 3)
    rz = Rotation.from_euler("z", 270, degrees=True).as_matrix()
    assert np.allclose(grid[7], rz @ rests[1]) and np.allclose(grid[0], rests[0])


def test_the_tabletop_start_recovers_a_lying_box_and_needs_its_inputs():
    from ngdata.pick import stable_poses

    box, T_true, cloud, scene = _lying_box_scene()
    rests = stable_poses(box, n=6)[:, :3, :3]
    conf = PoseConf(iterations=100, bf16=False, threshold=0.002, twins=False)
    est = estimate_baseline(BoxSDF(0.2), torch.zeros(4), cloud.points, np.zeros(3), 0.2, np.zeros(3), 0.1, conf,
                            np.random.default_rng(0), view_dir=cloud.points.mean(0) - scene.eye_m, scene=scene,
                            rest_rotations=rests)
    err = pose_errors(est.T_world_object, T_true, np.asarray(box.sample(2000, seed=0)), np.zeros(3))
    assert err["adds_mm"] < 3.0 and err["translation_mm"] < 1.0, err  # ADD-S: the sampling spacing
    with pytest.raises(NgModelError, match="pose.init=rest needs"):
        estimate_baseline(BoxSDF(0.2), torch.zeros(4), cloud.points, np.zeros(3), 0.2, np.zeros(3), 0.1,
                          PoseConf(init="rest", bf16=False), np.random.default_rng(0))
    with pytest.raises(NgModelError, match="pose.init='best'"):
        estimate_baseline(BoxSDF(0.2), torch.zeros(4), cloud.points, np.zeros(3), 0.2, np.zeros(3), 0.1,
                          PoseConf(init="best", bf16=False), np.random.default_rng(0))


def test_the_estimator_presets_set_the_pose_search():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from ngdata.config import CONF_DIR
    from ngmodel.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        default = OmegaConf.to_object(compose("pose"))
        grid = OmegaConf.to_object(compose("pose", overrides=["estimator=grid"]))
        mixed = OmegaConf.to_object(compose("pose", overrides=["estimator=grid", "pose.silhouette_weight=2.0"]))
        paper = OmegaConf.to_object(compose("pose", overrides=["estimator=paper"]))
    assert (default.estimator, default.pose.init, default.snap_to_rest) == ("tabletop", "rest", True)
    assert default.pose.table_weight > 0 and default.pose.silhouette_weight > 0
    assert (grid.estimator, grid.pose.init, grid.snap_to_rest) == ("grid", "grid", False)
    assert grid.pose.table_weight == 0 and grid.pose.silhouette_weight == 0
    assert mixed.pose.silhouette_weight == 2.0 and mixed.pose.init == "grid"  # a preset, then one setting changed
    # the paper's method alone: grid starts at the cloud's centre, no twins, no snapping, no table, 6-DoF contact
    assert (paper.estimator, paper.pose.init, paper.pose.depth_shifts, paper.pose.twins) == ("paper", "grid", [0.0], False)
    assert not (paper.snap_to_rest or paper.rest_on_table or paper.twin_fallback or paper.pose.contact_planar)
    assert paper.pose.contact_guard == 0 and paper.pose.table_weight == 0 == paper.pose.silhouette_weight


def test_each_resting_start_is_a_resting_orientation_standing_on_the_table():
    from scipy.spatial.transform import Rotation

    from ngmodel.pose import Scene, rest_grid

    box, T_true, cloud, _ = _lying_box_scene()
    corners = np.asarray(box.vertices)
    rests = Rotation.random(3, random_state=1).as_matrix()  # any orientations: none of them the truth's
    scene = Scene(corners, table_z_m=0.0, eye_m=None)
    conf = PoseConf(iterations=0, restarts=1, twins=False, bf16=False, table_weight=0.0)
    est = estimate_baseline(BoxSDF(0.2), torch.zeros(4), cloud.points, np.zeros(3), 0.2, np.zeros(3), 0.1, conf,
                            np.random.default_rng(0), scene=scene, rest_rotations=rests)
    T = est.T_world_object  # with no iterations, a start as it was made
    starts = rest_grid(rests, conf.rest_yaw_deg)
    assert np.abs(starts - T[:3, :3]).max(axis=(1, 2)).min() < 1e-5  # object to world: one of Rz @ rest
    assert abs((corners @ T[:3, :3].T + T[:3, 3])[:, 2].min()) < 1e-5  # its lowest corner on the table
