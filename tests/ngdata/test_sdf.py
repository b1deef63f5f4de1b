import numpy as np
import trimesh

from ngdata.sdf import SignedDistance


def box_sdf(p, half):
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0)
    return outside + inside


def test_sphere_matches_analytic():
    r = 0.05
    mesh = trimesh.creation.icosphere(subdivisions=6, radius=r)
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.1, 0.1, (20000, 3))
    d = SignedDistance(mesh.vertices, mesh.faces)(p)
    exact = np.linalg.norm(p, axis=1) - r
    assert np.abs(d - exact).max() < 1e-4
    assert (d[exact < -1e-3] < 0).all() and (d[exact > 1e-3] > 0).all()


def test_box_matches_analytic_inside_and_outside():
    half = np.array([0.03, 0.05, 0.08])
    mesh = trimesh.creation.box(extents=2 * half)
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.15, 0.15, (50000, 3))
    d, closest, face = SignedDistance(mesh.vertices, mesh.faces).query(p)
    assert np.abs(d - box_sdf(p, half)).max() < 1e-5
    # closest points lie on the surface and are |d| away
    assert np.abs(np.linalg.norm(p - closest, axis=1) - np.abs(d)).max() < 1e-5
    assert (face >= 0).all()


def test_threads_give_identical_results():
    mesh = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    p = np.random.default_rng(2).normal(0, 0.1, (30000, 3))
    s = SignedDistance(mesh.vertices, mesh.faces)
    np.testing.assert_array_equal(s(p, threads=1), s(p, threads=2))


def test_max_dist_marks_far_points():
    mesh = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    d, _, face = SignedDistance(mesh.vertices, mesh.faces).query(np.array([[1.0, 0, 0], [0.06, 0, 0]]), max_dist=0.1)
    assert face[0] == -1 and d[0] == np.float32(0.1)
    assert abs(d[1] - 0.01) < 1e-6


def test_winding_sign_tolerates_a_hole():
    mesh = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    holed = trimesh.Trimesh(mesh.vertices, mesh.faces[2:], process=False)  # one side open
    s = SignedDistance(holed.vertices, holed.faces, sign="winding")
    d = s(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.2]]))
    assert d[0] < 0 and d[1] > 0


def test_sign_is_right_at_ties_between_parts_of_the_surface():
    """Points as close to two parts of the surface as to each other: midway between two bodies
    (outside), the centre of a box (inside). Warp's summed normals cancel there."""
    a, b = trimesh.creation.box((0.1, 0.1, 0.1)), trimesh.creation.box((0.1, 0.1, 0.1))
    a.apply_translation((-0.1, 0, 0))
    b.apply_translation((0.1, 0, 0))
    two = trimesh.util.concatenate([a, b])
    np.testing.assert_allclose(SignedDistance(two.vertices, two.faces)(np.array([[0.0, 0, 0], [0, 0.01, 0.02]])),
                               [0.05, 0.05], atol=1e-6)
    box = trimesh.creation.box((0.1, 0.2, 0.1))
    np.testing.assert_allclose(SignedDistance(box.vertices, box.faces)(np.array([[0.0, 0, 0], [0, 0.03, 0]])),
                               [-0.05, -0.05], atol=1e-6)
