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
