import numpy as np
import pytest
import trimesh

from ngdata.contact import contact_map, object_point_set, scene_normalisation
from ngdata.objects import ObjectMesh


def _obj(mesh):
    return ObjectMesh("o", "test", mesh, np.zeros(3), "m", True, "as-is", {"mean_m": 0.0, "max_m": 0.0})


def test_point_set_is_fixed_by_its_seed_and_spread_out():
    obj = _obj(trimesh.creation.icosphere(subdivisions=4, radius=0.05))
    a, na = object_point_set(obj, 256, seed=1)
    b, _ = object_point_set(obj, 256, seed=1)
    np.testing.assert_array_equal(a, b)
    assert np.allclose(np.linalg.norm(a, axis=1), 0.05, atol=1e-3)
    assert np.allclose(np.einsum("ij,ij->i", na, a / 0.05), 1.0, atol=0.05)  # outward normals
    d = np.linalg.norm(a[:, None] - a[None], axis=2) + np.eye(256)
    assert d.min() > 0.004  # farthest-point samples do not bunch up


def test_contact_map_follows_exp_of_distance():
    hand = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    hand.apply_translation([0.11, 0, 0])  # faces at x = 0.10 .. 0.12
    pts = np.array([[0.10, 0, 0], [0.05, 0, 0], [0.0, 0, 0], [0.11, 0, 0]])
    phi = contact_map(pts, hand, alpha=0.05)
    np.testing.assert_allclose(phi, np.exp(-np.array([0.0, 0.05, 0.10, 0.0]) / 0.05), atol=1e-5)
    assert ((phi > 0) & (phi <= 1)).all()
    with pytest.raises(ValueError):
        contact_map(pts, hand, alpha=0)


def test_normalisation_puts_every_scene_in_the_unit_sphere():
    box = trimesh.creation.box(extents=[0.1, 0.2, 0.3])
    box.apply_translation([1.0, 2.0, 3.0])
    hands = [np.array([[1.0, 2.0, 3.4]]), np.array([[0.7, 2.0, 3.0]])]
    offset, scale = scene_normalisation(box.vertices, hands, margin=0.1)
    np.testing.assert_allclose(offset, [1, 2, 3])
    for p in [box.vertices, *hands]:
        assert (np.linalg.norm((p - offset) / scale, axis=1) <= 0.9 + 1e-9).all()
    assert scale == pytest.approx(0.4 / 0.9)


def test_object_normalisation_is_the_authors_rule_and_ignores_hands():
    from ngdata.contact import object_normalisation, points_outside_unit_sphere

    box = trimesh.creation.box(extents=[0.1, 0.2, 0.3])
    box.apply_translation([1.0, 2.0, 3.0])
    offset, scale = object_normalisation(box.vertices)
    np.testing.assert_allclose(offset, box.vertices.mean(0))
    assert scale == pytest.approx(3 * np.linalg.norm(box.vertices - offset, axis=1).max())
    # the older scene rule moves with the hands a store holds; the object rule has no hand input at all
    far_hand = [np.array([[1.0, 2.0, 3.5]])]
    assert scene_normalisation(box.vertices, far_hand)[1] > scene_normalisation(box.vertices, [])[1]
    assert points_outside_unit_sphere(far_hand[0], offset, scale) == 0
    assert points_outside_unit_sphere(np.array([[1.0, 2.0, 3.0 + 1.01 * scale]]), offset, scale) == 1
    with pytest.raises(ValueError, match="radius_factor"):
        object_normalisation(box.vertices, 0.5)


def test_point_set_is_the_fpsample_one():
    """object_point_set's farthest-point samples are those fpsample gave (stored point sets stay)."""
    fpsample = pytest.importorskip("fpsample")
    obj = _obj(trimesh.creation.box(extents=[0.1, 0.06, 0.03]))
    for n, seed in ((256, 1), (2048, 5)):
        pts, nrm = obj.sample_surface(n * 8, seed=seed)
        idx = fpsample.fps_sampling(np.ascontiguousarray(pts, np.float32), n, start_idx=0)
        a, na = object_point_set(obj, n, seed=seed)
        np.testing.assert_array_equal(a, pts[idx])
        np.testing.assert_array_equal(na, nrm[idx])
