import numpy as np
import trimesh

from ngdata.sdf import SignedDistance
from ngdata.sdf_samples import SDFSettings, pointcloud_sdf, sample_scene_sdf, uniform_in_ball
from ngdata.views import render_views


def _scene():
    box = trimesh.creation.box(extents=[0.5, 0.3, 0.6])
    ball = trimesh.creation.box(extents=[0.2, 0.25, 0.3])  # the "hand": a smaller tilted box
    ball.apply_transform(trimesh.transformations.rotation_matrix(0.5, [1, 1, 0]))
    ball.apply_translation([0.45, 0, 0])
    return box, ball


def test_uniform_in_ball_stays_inside():
    p = uniform_in_ball(5000, np.random.default_rng(0))
    r = np.linalg.norm(p, axis=1)
    assert r.max() <= 1 and abs(np.median(r) - 0.5 ** (1 / 3)) < 0.02  # the median radius of a uniform ball


def test_samples_are_balanced_and_ordered_inside_then_outside():
    box, ball = _scene()
    sb, sh = SignedDistance(box.vertices, box.faces), SignedDistance(ball.vertices, ball.faces)
    s = SDFSettings(num_samples=4000)
    surf_obj, surf_hand = box.sample(3000), ball.sample(3000)
    xyz, val = sample_scene_sdf(surf_obj, surf_hand, sb, sh, np.random.default_rng(1), s)
    assert xyz.shape == (4000, 3) and val.shape == (4000, 2)
    inside = (val < 0).any(axis=1)
    assert inside[:2000].all() and not inside[2000:].any()
    np.testing.assert_allclose(val[:, 0], sb(xyz), atol=1e-5)  # the values are the object's SDF
    np.testing.assert_allclose(val[:, 1], sh(xyz), atol=1e-5)
    near = np.abs(val).min(axis=1) < 0.08
    assert near.mean() > 0.9  # 95 % perturbed from the surfaces
    assert (np.abs(val[:, 1]) < 0.08).mean() > 0.3  # the hand surface gets its share
    xyz2, _ = sample_scene_sdf(surf_obj, surf_hand, sb, sh, np.random.default_rng(1), s)
    np.testing.assert_array_equal(xyz, xyz2)  # seeded


def test_pointcloud_sdf_agrees_with_the_exact_mesh_sdf():
    """The paper's way (rendered cloud, nearest point, normal vote) against exact distances."""
    box, ball = _scene()
    views = render_views([box, ball], n_views=32, size=128, voxel_m=0.01)
    rng = np.random.default_rng(0)
    q = box.sample(2000) + rng.normal(scale=0.03, size=(2000, 3))
    on_box = views.labels == 0
    d_pc = pointcloud_sdf(views.points[on_box], views.normals[on_box], q, k=16)
    d_mesh = SignedDistance(box.vertices, box.faces)(q)
    sure = np.abs(d_mesh) > 0.01
    assert np.mean(np.sign(d_pc[sure]) == np.sign(d_mesh[sure])) > 0.97
    assert np.median(np.abs(d_pc - d_mesh)) < 0.01  # within the cloud spacing


def test_pointcloud_sdf_signs_on_a_sphere():
    n = trimesh.creation.icosphere(subdivisions=4).vertices
    q = np.array([[0, 0, 0.5], [0, 0, 1.5], [0.2, 0.1, 0.0]])
    d = pointcloud_sdf(n, n, q, k=8)
    np.testing.assert_allclose(d, [-0.5, 0.5, -np.linalg.norm(n, axis=1).min() + np.linalg.norm(q[2])], atol=0.05)


def test_hand_shell_reaches_the_free_space_around_the_hand():
    """shell_fraction draws hand-seeded points at a wider scale: more samples 0.05-0.2 from the hand,
    still balanced and exactly labelled; 0 (the default) draws exactly the paper's samples."""
    box, ball = _scene()
    sb, sh = SignedDistance(box.vertices, box.faces), SignedDistance(ball.vertices, ball.faces)
    surf_obj, surf_hand = box.sample(3000), ball.sample(3000)
    base = SDFSettings(num_samples=4000)
    xyz0, val0 = sample_scene_sdf(surf_obj, surf_hand, sb, sh, np.random.default_rng(1), base)
    xyz_z, _ = sample_scene_sdf(surf_obj, surf_hand, sb, sh, np.random.default_rng(1),
                                SDFSettings(num_samples=4000, shell_fraction=0.0, shell_sigma=0.3))
    np.testing.assert_array_equal(xyz0, xyz_z)  # a zero share changes nothing, byte for byte
    xyz1, val1 = sample_scene_sdf(surf_obj, surf_hand, sb, sh, np.random.default_rng(1),
                                  SDFSettings(num_samples=4000, shell_fraction=0.3, shell_sigma=0.08))
    inside = (val1 < 0).any(axis=1)
    assert inside[:2000].all() and not inside[2000:].any()
    np.testing.assert_allclose(val1[:, 1], sh(xyz1), atol=1e-5)

    def free(v):  # outside both surfaces, 0.05-0.2 from the hand
        return ((v >= 0.05).all(axis=1) & (v[:, 1] < 0.2)).sum()

    assert free(val1) > 3 * free(val0)
    xyz2, val2 = sample_scene_sdf(surf_obj, surf_hand, sb, sh, np.random.default_rng(1),
                                  SDFSettings(num_samples=4000, shell_fraction=0.3, shell_sigma=0.08, shell_from="both"))

    def free_obj(v):  # outside both, 0.05-0.2 from the object and beyond 0.2 of the hand
        return ((v >= 0.05).all(axis=1) & (v[:, 0] < 0.2) & (v[:, 1] > 0.2)).sum()

    assert free_obj(val2) > 2 * free_obj(val1)  # shell_from=both also reaches the object's free space


def test_bad_shell_settings_are_refused():
    import pytest

    box, ball = _scene()
    sb, sh = SignedDistance(box.vertices, box.faces), SignedDistance(ball.vertices, ball.faces)
    args = (box.sample(100), ball.sample(100), sb, sh, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"sdf.shell_fraction=0.99: must be in \[0, sdf.near_fraction\]"):
        sample_scene_sdf(*args, SDFSettings(num_samples=100, shell_fraction=0.99))
    with pytest.raises(ValueError, match=r"sdf.shell_from='arm': use hand or both"):
        sample_scene_sdf(*args, SDFSettings(num_samples=100, shell_fraction=0.2, shell_from="arm"))
    with pytest.raises(ValueError, match=r"sdf.shell_sigma=0"):
        sample_scene_sdf(*args, SDFSettings(num_samples=100, shell_fraction=0.2, shell_sigma=0))
