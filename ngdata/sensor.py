"""What a real depth camera makes of a scene: a noise model applied to one exact camera view.

:func:`observe` turns the exact per-pixel hits of one pinhole camera (:class:`ngdata.raycast.CameraHits`,
a single view) into the cloud a structured-light or stereo depth sensor would give, effect by effect,
each one a field of :class:`SensorModel` (zero turns it off):

- **axial noise** growing with depth and with the angle of incidence: for the Kinect, Nguyen, Izadi
  and Lovell (3DIMPVT 2012) fit sigma_z(z, theta) = 0.0012 + 0.0019 (z - 0.4)^2
  + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2 metres (z in metres, theta in radians);
- **lateral noise** of the pixel position, sigma_L = 0.8 + 0.035 theta / (pi/2 - theta) pixels (the
  same paper; in pixels of the sensor's own image, scaled here to the rendered image);
- **quantisation** of the disparity d = f b / z to steps of a fraction of a pixel (Khoshelham and
  Elberink, Sensors 2012: the depth resolution falls with z^2); f, b and the step are the sensor's;
- **missing pixels**: a base dropout, and every pixel seen at more than ``max_incidence_deg``;
- **flying pixels** at depth edges: a pixel whose neighbour lies more than ``edge_jump_m`` behind it
  takes, with probability ``flying_fraction``, a depth between the two (mixed returns; Sabov and
  Krueger 2008 on time-of-flight, and the interpolated edges of stereo matching);
- **segmentation leftovers**: the object's mask grown by ``mask_grow_px`` pixels keeps the table
  pixels it covers, as a segmentation network's mask does.

Geometry that differs from the model (a few percent of scale, a smooth surface perturbation) is
:func:`perturb_mesh`. All randomness comes from the ``rng`` passed in.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ngdata.errors import NgDataError


@dataclass
class SensorModel:
    """A depth sensor's effects (``observation.*``); :data:`SENSORS` names the presets."""

    name: str = "clean"
    depth_noise_m: float = 0.002  # constant axial sigma (the clean model), added to the Kinect fit below
    kinect_axial: bool = False  # sigma_z(z, theta) of Nguyen et al. 2012
    lateral_px: bool = False  # sigma_L(theta) of Nguyen et al. 2012, in the sensor's pixels
    sensor_width_px: int = 640  # the sensor's image width (lateral noise and disparity are in its pixels)
    sensor_fov_deg: float = 57.0  # its horizontal field of view (the Kinect's)
    baseline_m: float = 0.075  # projector-camera (or stereo) baseline
    disparity_step_px: float = 0.0  # disparity quantisation step (1/8 px for the Kinect); 0: none
    dropout: float = 0.0  # share of pixels lost at random
    max_incidence_deg: float = 90.0  # pixels seen at a larger angle of incidence are lost
    flying_fraction: float = 0.0  # share of depth-edge pixels that return a depth between the two sides
    edge_jump_m: float = 0.02  # a neighbour this much deeper makes a depth edge
    mask_grow_px: int = 0  # the object mask grown by this many pixels (table pixels it covers are kept)

    def check(self) -> SensorModel:
        checks = {"depth_noise_m": self.depth_noise_m >= 0, "sensor_width_px": self.sensor_width_px >= 8,
                  "sensor_fov_deg": 0 < self.sensor_fov_deg < 180, "baseline_m": self.baseline_m > 0,
                  "disparity_step_px": self.disparity_step_px >= 0, "dropout": 0 <= self.dropout < 1,
                  "max_incidence_deg": 0 < self.max_incidence_deg <= 90, "flying_fraction": 0 <= self.flying_fraction <= 1,
                  "edge_jump_m": self.edge_jump_m > 0, "mask_grow_px": self.mask_grow_px >= 0}
        for key, ok in checks.items():
            value = getattr(self, key)
            if not (ok and np.isfinite(value)):
                raise NgDataError(f"observation.{key}={value}: out of range")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


#: Named sensor models: ``clean`` is the constant-noise view the pose experiments used until now;
#: ``kinect`` applies every effect with the published Kinect figures (the realistic model).
SENSORS = {
    "clean": SensorModel(),
    "kinect": SensorModel(name="kinect", depth_noise_m=0.0, kinect_axial=True, lateral_px=True,
                          disparity_step_px=0.125, dropout=0.02, max_incidence_deg=80.0, flying_fraction=0.5,
                          edge_jump_m=0.02, mask_grow_px=2),
}


def sensor_model(name: str, **overrides) -> SensorModel:
    """A preset of :data:`SENSORS` with fields replaced."""
    if name not in SENSORS:
        from ngdata.errors import UnknownNameError

        raise UnknownNameError("sensor model", name, list(SENSORS))
    return SensorModel(**{**SENSORS[name].to_dict(), **overrides}).check()


def _incidence(normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(H,) angle between the ray and the surface normal, radians in [0, pi/2]."""
    c = np.abs(np.einsum("ij,ij->i", normals, dirs))
    return np.arccos(np.clip(c, 0.0, 1.0))


def observe(hits, extrinsics: np.ndarray, size: int, fov_deg: float, object_label: int,
            model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) world points of the object as ``model`` sees it from one camera.

    Parameters
    ----------
    hits : the exact hits of that one camera (``CameraHits`` of a single view: ``pixel``, ``depth``,
        ``label``, ``normals``, ``points``; world frame, metres)
    extrinsics : (4, 4) world -> camera (OpenGL axes: x right, y up, looking down -z)
    size, fov_deg : the square image's width in pixels and its field of view
    object_label : the label of the object's mesh in ``hits`` (others: the table, ...)
    """
    from ngdata.raycast import intrinsics

    fx, fy, cx, cy = intrinsics(size, fov_deg)
    n_pix = size * size
    depth = np.full(n_pix, np.inf)
    label = np.full(n_pix, -1, np.int64)
    depth[hits.pixel] = hits.depth
    label[hits.pixel] = hits.label
    E = np.asarray(extrinsics, np.float64)
    R, t = E[:3, :3], E[:3, 3]
    eye = -R.T @ t
    dirs = hits.points - eye
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    theta = np.full(n_pix, np.pi / 2)
    theta[hits.pixel] = _incidence(hits.normals, dirs)

    obj = label == object_label
    keep = obj.copy()
    if model.mask_grow_px > 0:  # segmentation leftovers: the grown mask keeps what it covers
        grown = obj.reshape(size, size)
        for _ in range(int(model.mask_grow_px)):
            g = grown.copy()
            g[1:, :] |= grown[:-1, :]
            g[:-1, :] |= grown[1:, :]
            g[:, 1:] |= grown[:, :-1]
            g[:, :-1] |= grown[:, 1:]
            grown = g
        keep = grown.ravel() & np.isfinite(depth)

    z = depth.copy()
    if model.flying_fraction > 0:  # mixed returns at depth edges: between the pixel and its deeper neighbour
        img = depth.reshape(size, size)
        behind = np.zeros((size, size))
        finite = np.isfinite(img)
        for shifted in (np.roll(img, 1, 0), np.roll(img, -1, 0), np.roll(img, 1, 1), np.roll(img, -1, 1)):
            jump = np.full_like(img, np.inf)  # a miss behind: the far background
            both = finite & np.isfinite(shifted)
            jump[both] = shifted[both] - img[both]
            behind = np.maximum(behind, np.where(finite, jump, 0.0))
        behind[[0, -1], :] = 0.0  # no neighbour across the image border
        behind[:, [0, -1]] = 0.0
        behind = behind.ravel()
        edge = keep & (behind > model.edge_jump_m)
        fly = edge & (rng.random(n_pix) < model.flying_fraction)
        far = np.where(np.isfinite(behind), behind, 0.5)  # into the void: up to half a metre
        z[fly] = depth[fly] + rng.random(int(fly.sum())) * far[fly]

    lost = ~np.isfinite(z) | (np.degrees(theta) > model.max_incidence_deg)
    if model.dropout > 0:
        lost |= rng.random(n_pix) < model.dropout
    keep &= ~lost

    idx = np.flatnonzero(keep)
    zk, th = z[idx], np.minimum(theta[idx], np.radians(89.0))
    sigma = np.full(len(idx), float(model.depth_noise_m))
    if model.kinect_axial:
        sigma = sigma + 0.0012 + 0.0019 * (zk - 0.4) ** 2 + 0.0001 / np.sqrt(zk) * th**2 / (np.pi / 2 - th) ** 2
    zk = zk + rng.normal(size=len(idx)) * sigma
    f_sensor = 0.5 * model.sensor_width_px / np.tan(np.radians(model.sensor_fov_deg) / 2)
    if model.disparity_step_px > 0:  # disparity d = f b / z, rounded to steps of the sensor's sub-pixel
        d = f_sensor * model.baseline_m / zk
        d = np.maximum(np.round(d / model.disparity_step_px), 1) * model.disparity_step_px
        zk = f_sensor * model.baseline_m / d
    row, col = np.divmod(idx, size)
    u, v = col + 0.5, row + 0.5
    if model.lateral_px:  # sigma_L in the sensor's pixels, in the rendered image's pixels here
        s_l = (0.8 + 0.035 * th / (np.pi / 2 - th)) * fx / f_sensor
        u = u + rng.normal(size=len(idx)) * s_l
        v = v + rng.normal(size=len(idx)) * s_l
    p_cam = np.stack([(u - cx) / fx * zk, -(v - cy) / fy * zk, -zk], axis=1)
    return (p_cam - t) @ R  # camera -> world: R^T (p - t)


def perturb_mesh(mesh, scale_sigma: float, bump_m: float, wavelength_m: float, rng: np.random.Generator):
    """A copy of ``mesh`` (trimesh, metres) as a real instance differs from its model: scaled by
    1 + N(0, scale_sigma^2) about its centroid, and each vertex moved along its normal by a smooth
    random field (8 random plane waves of wavelength ``wavelength_m``, peak amplitude ``bump_m``).
    Vertices only move: a watertight mesh stays watertight. Returns (mesh, {"scale": s, "bump_m": max |offset|})."""
    m = mesh.copy()
    c = m.centroid
    s = 1.0 + scale_sigma * float(rng.normal())
    v = (m.vertices - c) * s + c
    offset = np.zeros(len(v))
    if bump_m > 0:
        k = rng.normal(size=(8, 3))
        k *= 2 * np.pi / wavelength_m / np.linalg.norm(k, axis=1, keepdims=True)
        phase = rng.uniform(0, 2 * np.pi, 8)
        offset = np.sin(v @ k.T + phase).sum(axis=1)
        offset *= bump_m / max(np.abs(offset).max(), 1e-12)
        v = v + m.vertex_normals * offset[:, None]
    m.vertices = v
    return m, {"scale": s, "bump_m": float(np.abs(offset).max())}
