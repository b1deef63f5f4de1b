import numpy as np
import trimesh

from ngdata.sdf import SignedDistance
from ngdata.views import fibonacci_directions, render_views, voxel_downsample


def test_fibonacci_directions_cover_the_sphere():
    d = fibonacci_directions(128)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.abs(d.mean(axis=0)).max() < 0.02  # balanced
    assert (d[:, 2] > 0.9).any() and (d[:, 2] < -0.9).any()


def test_voxel_downsample_keeps_one_point_per_cell():
    p = np.array([[0.0001, 0, 0], [0.0002, 0, 0], [0.003, 0, 0]])
    assert list(voxel_downsample(p, 0.002)) == [0, 2]


def test_rendered_points_lie_on_the_surfaces_with_the_right_labels():
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.015)
    ball.apply_translation([0.06, 0, 0])
    views = render_views([box, ball], n_views=16, size=96, voxel_m=0.002)
    assert len(views.points) > 500 and views.extrinsics.shape == (16, 4, 4)
    assert set(np.unique(views.labels)) == {0, 1}
    for i, mesh in enumerate((box, ball)):
        d = SignedDistance(mesh.vertices, mesh.faces)(views.points[views.labels == i])
        assert np.percentile(np.abs(d), 95) < 0.002  # on that mesh's surface, within a few mm
    # every face of the box was seen by some camera
    p = views.points[views.labels == 0]
    for axis, half in enumerate((0.03, 0.02, 0.04)):
        if axis == 0:
            assert (p[:, 0] < -half + 1e-3).any()  # the +x face is hidden by the ball partly
        else:
            assert (p[:, axis] > half - 1e-3).any() and (p[:, axis] < -half + 1e-3).any()


def test_rendered_normals_face_outwards():
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    views = render_views([box], n_views=16, size=96, voxel_m=0.002)
    p, n = views.points, views.normals
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    # the outward normal of the face each point lies on: the axis where the point touches the box
    half = np.array([0.03, 0.02, 0.04])
    axis = np.argmax(np.abs(p) / half, axis=1)
    true = np.zeros_like(p)
    true[np.arange(len(p)), axis] = np.sign(p[np.arange(len(p)), axis])
    assert np.mean(np.einsum("ij,ij->i", n, true) > 0.95) > 0.95


def test_partial_cloud_sees_only_the_object_from_one_side():
    from ngdata.views import render_partial

    box = trimesh.creation.box(extents=[0.1, 0.06, 0.2])
    T = np.eye(4)
    T[2, 3] = 0.1  # standing on the table
    clean = render_partial(box, T, elevation_deg=30, azimuth_deg=0, depth_noise_m=0.0)
    local = clean.points - T[:3, 3]
    d = SignedDistance(box.vertices, box.faces)(local)
    assert len(local) > 300 and np.percentile(np.abs(d), 99) < 0.002
    side = local[:, 2] < 0.1 - 0.002  # below the top face, which the camera (up at +x) also sees
    assert side.sum() > 100 and local[side, 0].min() > 0.05 - 0.002  # the +x face only, never the back
    assert local[:, 2].min() > -0.1 - 0.002  # no table points
    noisy = render_partial(box, T, elevation_deg=30, azimuth_deg=0, depth_noise_m=0.003,
                           rng=np.random.default_rng(0))
    dn = SignedDistance(box.vertices, box.faces)(noisy.points - T[:3, 3])
    assert 0.0015 < np.std(dn) < 0.0045  # the noise level shows in the distances to the surface


def test_rendered_points_lie_on_the_surface():
    """Depth unprojection uses the renderer's pixel convention: no half-pixel shift of the cloud."""
    import trimesh

    from ngdata.views import render_partial

    box = trimesh.creation.box(extents=[0.08, 0.06, 0.16])
    T = np.eye(4)
    T[:3, 3] = [0.05, -0.02, 0.08]
    for size, azimuth in ((128, 30.0), (200, 120.0)):
        cloud = render_partial(box, T, azimuth_deg=azimuth, depth_noise_m=0.0, size=size)
        d = np.abs(trimesh.proximity.signed_distance(box, cloud.points - T[:3, 3]))
        assert d.mean() < 2e-4, (size, d.mean())  # was 1.0-1.8 mm with pixel-centre sampling
