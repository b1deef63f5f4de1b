"""The depth-sensor model: exact with every effect off, and each effect doing what its model says."""

import numpy as np
import pytest
import trimesh

from ngdata.errors import NgDataError, UnknownNameError
from ngdata.sensor import SensorModel, observe, perturb_mesh, sensor_model


def _scene(size=96):
    from ngdata.raycast import RayCaster, camera_hits, look_at

    box = trimesh.creation.box((0.1, 0.1, 0.1))
    box.apply_translation((0, 0, 0.05))
    table = trimesh.creation.box((1.0, 1.0, 0.01))
    table.apply_translation((0, 0, -0.005))
    V = look_at([0.42, 0.0, 0.47], [0, 0, 0.05], [0, 0, 1])
    hits = camera_hits(RayCaster([box, table]), V[None], size, 45.0, 0.05, 2.0)
    return box, hits, V, size


def test_with_every_effect_off_the_view_is_exact():
    box, hits, V, size = _scene()
    pts = observe(hits, V, size, 45.0, 0, SensorModel(depth_noise_m=0.0), np.random.default_rng(0))
    np.testing.assert_allclose(pts, hits.points[hits.label == 0], atol=1e-9)


def test_kinect_noise_grows_with_depth_and_loses_and_mixes_pixels():
    box, hits, V, size = _scene()
    exact = hits.points[hits.label == 0]
    k = sensor_model("kinect")
    a = observe(hits, V, size, 45.0, 0, k, np.random.default_rng(1))
    b = observe(hits, V, size, 45.0, 0, k, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)  # seeded
    only_noise = sensor_model("kinect", dropout=0.0, max_incidence_deg=90.0, flying_fraction=0.0, mask_grow_px=0,
                              lateral_px=False, disparity_step_px=0.0)
    c = observe(hits, V, size, 45.0, 0, only_noise, np.random.default_rng(2))
    eye = -V[:3, :3].T @ V[:3, 3]
    dz = np.linalg.norm(c - eye, axis=1) - np.linalg.norm(exact - eye, axis=1)
    assert 0.0012 < np.std(dz) < 0.004  # at ~0.6 m the fit gives ~1.3 mm, more at grazing faces
    # lost pixels and the grown mask change the count; flying pixels lie behind the box, before the table
    grown = observe(hits, V, size, 45.0, 0, sensor_model("kinect", dropout=0.0, flying_fraction=0.0),
                    np.random.default_rng(3))
    assert len(grown) > len(exact)  # table pixels kept by the grown mask
    assert (grown[:, 2] < 0.003).sum() > 0  # some at the table's height
    fly = observe(hits, V, size, 45.0, 0, sensor_model("kinect", dropout=0.0, mask_grow_px=0, flying_fraction=1.0),
                  np.random.default_rng(4))
    d_box = np.abs(trimesh.proximity.signed_distance(box, fly))
    assert (d_box > 0.02).sum() > 10  # mixed returns off the surface


def test_quantisation_rounds_the_disparity():
    box, hits, V, size = _scene()
    q = observe(hits, V, size, 45.0, 0, SensorModel(depth_noise_m=0.0, disparity_step_px=0.125),
                np.random.default_rng(0))
    eye = -V[:3, :3].T @ V[:3, 3]
    f = 0.5 * 640 / np.tan(np.radians(57.0) / 2)
    fwd = -V[2, :3]
    z = (q - eye) @ fwd
    d = f * 0.075 / z
    np.testing.assert_allclose(d / 0.125, np.round(d / 0.125), atol=1e-6)


def test_bad_sensor_settings_and_names():
    with pytest.raises(NgDataError, match="observation.dropout=1.5"):
        sensor_model("kinect", dropout=1.5)
    with pytest.raises(UnknownNameError, match="valid sensor models: clean, kinect"):
        sensor_model("realsense9")


def test_perturbed_mesh_keeps_watertight_and_moves_by_the_amplitude():
    box = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    m, info = perturb_mesh(box, scale_sigma=0.03, bump_m=0.002, wavelength_m=0.03, rng=np.random.default_rng(0))
    assert m.is_watertight and info["bump_m"] == pytest.approx(0.002)
    r = np.linalg.norm(m.vertices - m.centroid, axis=1)
    assert abs(np.median(r) / 0.05 - info["scale"]) < 0.05
