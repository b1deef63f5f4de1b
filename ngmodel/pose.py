"""6D object pose from a single-view partial cloud with the learned SDFs (paper section 3.4, C.2).

Frames and units: the observed points are in the world frame (table top at z = 0, metres); a pose
hypothesis maps them into the object frame as ``x_o = R (x_w - c) + u`` with ``c`` the cloud's
centroid, so ``T_world_object = [R^T | c - R^T u]``. The decoder sees normalised object-frame
points ``(x_o - offset) / scale``; objectives are in normalised SDF units.

- :func:`estimate_baseline`: minimise mean |f_o(x_o, z)| over the observed points; the cloud's
  centroid starts at the object's centre (the paper's initialisation; ``depth_shifts`` adds
  starts with the centre pushed back along the viewing direction), ``R`` at a random pick among
  the five best rotations of a 45-degree yaw / pitch / roll grid; if the objective ends above a
  threshold, the next pick is tried (bounded restarts); the best result is kept.
- Scene terms (:class:`Scene`, where the table and camera are known): the object's lowest point on
  the table (``table_weight``) and its surface inside the rays of the observed points
  (``silhouette_weight``); with ``init="rest"`` the starts are the object's resting orientations at
  every ``rest_yaw_deg`` of yaw, standing on the table (:func:`rest_grid`). The ``tabletop``
  estimator preset (conf/estimator/) turns these on; ``grid`` is the paper's search.
- Symmetric twins (``twins``): a single view of a box, a can or a bottle fits the object turned
  180 degrees about one of its principal axes about as well as the truth. The best estimate's three
  twins are refined briefly and kept, with the estimate, as :attr:`PoseEstimate.alternatives`
  while their objective stays within ``twin_tolerance`` x the best: the
  observation cannot tell them apart, so the pick test executes the first of them, in objective
  order, that leaves a reachable grasp (``ngmodel.downstream.first_reachable``). The other twins
  are :attr:`PoseEstimate.fallbacks`, tried only where none of those leaves one
  (``ngmodel.downstream.reachable_hypothesis``).
- :func:`refine_with_contact`: from the baseline pose, add mean |f_h(x_g, z*)| over the observed
  points ``x_g`` matched to the chosen grasp's contact points (object points with a high contact
  map value, moved by the baseline pose, nearest observed point within a radius); by default
  (``contact_planar``) only along the table: yaw about the world's vertical and x, y
  (:func:`planar_pose`).
- :func:`pose_errors`: rotation error (degrees), translation error of the object's centre (mm),
  ADD-S (mm) over the object's points.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, field

import numpy as np
import torch

from ngmodel.errors import NgModelError
from ngmodel.speed import autocast_bf16

log = logging.getLogger(__name__)


@dataclass
class PoseConf:
    """``pose.*``: the optimisation (the scene generation is in ``PoseRunConf``)."""

    max_points: int = 500  # observed points used (a seeded subsample)
    grid_deg: float = 45.0
    top_k: int = 5
    iterations: int = 150
    lr: float = 0.02
    threshold: float = 0.01  # accept a run whose objective (mean |f_o| plus the scene terms, normalised) is below this
    restarts: int = 5  # runs at most (each from another of the top-k grid rotations)
    depth_shifts: list[float] = field(default_factory=lambda: [0.0, 0.3, 0.6])  # grid translations: the
    # object's centre this many object radii beyond the cloud's centroid along the viewing direction
    # (a single view sees the near side, so the centroid sits in front of the centre); [0.0]: the paper's
    grid_points: int = 200  # observed points used to score the grid
    contact_points: int = 32  # contact points of the chosen grasp (highest contact-map values)
    contact_min_phi: float = 0.3
    contact_match_m: float = 0.03  # a contact point without an observed point this close is dropped
    contact_weight: float = 1.0
    contact_iterations: int = 100
    contact_planar: bool = True  # the contact refinement turns the object only about the world's vertical
    # and moves it only along the table (yaw, x, y): the object rests on the table in the baseline's
    # resting pose, and the hand term cannot tilt it off a good object fit (demo model, 20 trials: pick
    # success with contact 0.65 against 0.40 unconstrained, baseline 0.60; docs/results.md)
    contact_guard: float = 1.25  # the contact refinement is kept only while the object evidence (mean |f_o|
    # plus the scene terms, without the hand term) stays within this x its value at the start pose; otherwise
    # the start pose stands (0: always keep)
    domain_radius: float = 0.9  # observed points beyond this (normalised) radius are penalised by their
    # distance: the decoder is trained inside the unit ball only
    code: str = "random"  # the object SDF's code: "random", an arbitrary training code (the paper);
    # "typical", the one whose object SDF is nearest the per-point median over all codes (typical_code)
    twins: bool = True  # also keep the estimate's 180-degree twins about the object's principal axes
    twin_iterations: int = 50  # refinement of the twins (Adam), kept where it lowers the objective
    twin_lr_factor: float = 0.25  # the twins' learning rate, x lr
    twin_tolerance: float = 1.5  # a twin is kept while its objective <= this x the best
    init: str = "auto"  # start rotations: "grid", the yaw / pitch / roll grid (the paper); "rest", the
    # object's resting orientations (``rest_rotations``) at every ``rest_yaw_deg`` of yaw, each start
    # standing on the table (needs ``scene`` with the table); "auto": "rest" where both are given
    rest_yaw_deg: float = 15.0
    table_weight: float = 1.0  # the object rests on the table: x |height of its lowest point| (normalised);
    # needs ``scene`` (0: off, the paper's objective)
    silhouette_weight: float = 1.0  # the object stays inside the view's silhouette: x mean distance
    # (normalised) of its surface points' rays beyond the nearest observed ray; needs the camera (0: off)
    silhouette_tolerance: float = 1.0  # rays this many x the cloud's median ray spacing off are free
    scene_points: int = 256  # object surface points for the two scene terms (a seeded subsample)
    bf16: bool | None = None
    seed: int = 0

    def check(self, prefix: str = "pose") -> PoseConf:
        """Refuse settings no pose search runs with (one line naming ``pose.KEY``), before any work."""
        from ngmodel.errors import require, require_number

        for key in ("max_points", "top_k", "restarts", "grid_points", "contact_points", "scene_points"):
            require_number(f"{prefix}.{key}", getattr(self, key), 1, whole=True)
        for key in ("iterations", "contact_iterations", "twin_iterations", "seed"):
            require_number(f"{prefix}.{key}", getattr(self, key), 0, whole=True)
        for key in ("lr", "threshold", "contact_match_m", "domain_radius", "twin_lr_factor"):
            require_number(f"{prefix}.{key}", getattr(self, key), 0, low_open=True)
        for key in ("contact_weight", "contact_guard", "table_weight", "silhouette_weight", "silhouette_tolerance"):
            require_number(f"{prefix}.{key}", getattr(self, key), 0)
        require_number(f"{prefix}.grid_deg", self.grid_deg, 0, 360, low_open=True)
        require_number(f"{prefix}.rest_yaw_deg", self.rest_yaw_deg, 0, 360, low_open=True)
        require_number(f"{prefix}.contact_min_phi", self.contact_min_phi, 0, 1)
        require_number(f"{prefix}.twin_tolerance", self.twin_tolerance, 1)
        shifts = list(self.depth_shifts)
        require(len(shifts) > 0 and all(isinstance(x, int | float) and np.isfinite(x) for x in shifts),
                f"{prefix}.depth_shifts", shifts, "must be a non-empty list of finite numbers (object radii)")
        require(self.code in ("random", "typical"), f"{prefix}.code", self.code, "expected 'random' or 'typical'")
        require(self.init in ("grid", "rest", "auto"), f"{prefix}.init", self.init, "expected 'grid', 'rest' or 'auto'")
        return self


@dataclass
class Scene:
    """What the robot knows of the scene besides the cloud (world frame, metres): the table plane and
    the camera's position. With it the objective adds two terms (``table_weight``,
    ``silhouette_weight``): a single view of the near side of a bottle lying down fits about as well
    slid along its axis and sunk into the table, but such a pose puts the object below the table and
    outside the part of the image where the object was seen."""

    object_points_m: np.ndarray  # (m, 3) surface points, object frame
    table_z_m: float | None = 0.0  # None: no table term
    eye_m: np.ndarray | None = None  # (3,) camera position; None: no silhouette term


class _SceneTerms:
    """:class:`Scene` in the centred frame of one observed cloud, as torch tensors."""

    def __init__(self, scene: Scene, points_w: np.ndarray, cen: np.ndarray, conf: PoseConf, scale_m: float,
                 rng: np.random.Generator):
        pts = np.asarray(scene.object_points_m, float).reshape(-1, 3)
        if len(pts) > conf.scene_points:
            pts = pts[rng.choice(len(pts), conf.scene_points, replace=False)]
        self.points_o = torch.as_tensor(pts, dtype=torch.float32)
        self.scale = float(scale_m)
        self.w_table = conf.table_weight if scene.table_z_m is not None else 0.0
        self.table_c = 0.0 if scene.table_z_m is None else float(scene.table_z_m - cen[2])
        self.w_sil = conf.silhouette_weight if scene.eye_m is not None else 0.0
        self.eye_c = self.rays = None
        if self.w_sil > 0:
            self.eye_c = torch.as_tensor(np.asarray(scene.eye_m, float) - cen, dtype=torch.float32)
            p = np.asarray(points_w, float)
            if len(p) > 2000:
                p = p[rng.choice(len(p), 2000, replace=False)]
            rays = p - np.asarray(scene.eye_m, float)
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            self.rays = torch.as_tensor(rays, dtype=torch.float32)
            self.tol = conf.silhouette_tolerance * ray_spacing(rays)

    def penalty(self, R: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """(H,) the scene terms of H poses (R (H, 3, 3), u (H, 3)), normalised units."""
        pw = _centred_world(R, u, self.points_o)
        out = torch.zeros(len(R))
        if self.w_table > 0:
            out = out + self.w_table * (pw[..., 2].min(-1).values - self.table_c).abs() / self.scale
        if self.w_sil > 0:
            d = pw - self.eye_c
            dist = d.norm(dim=-1)
            cos = torch.einsum("hmi,ni->hmn", d / dist[..., None], self.rays).max(-1).values
            angle = torch.sqrt(2 * torch.relu(1 - cos) + 1e-12)  # ~ the angle to the nearest observed ray
            out = out + self.w_sil * (torch.relu(angle - self.tol) * dist).mean(-1) / self.scale
        return out


def _centred_world(R: torch.Tensor, u: torch.Tensor, points_o: torch.Tensor) -> torch.Tensor:
    """(H, m, 3) object-frame points (m, 3) in the world, minus the cloud's centroid, under H poses
    (R (H, 3, 3), u (H, 3)): the inverse of ``x_o = R (x_w - c) + u``, i.e. ``R^T (p - u)``."""
    return torch.einsum("hji,hmj->hmi", R, points_o[None] - u[:, None])


def ray_spacing(rays: np.ndarray) -> float:
    """Median angle (radians) between each unit ray (n, 3) and its nearest neighbour: the view's
    pixel pitch as the cloud samples it."""
    from scipy.spatial import cKDTree

    if len(rays) < 2:
        return 0.0
    d, _ = cKDTree(rays).query(rays, k=2)
    return float(np.median(d[:, 1]))


@dataclass
class PoseEstimate:
    T_world_object: np.ndarray  # (4, 4)
    objective: float  # mean |f_o| plus the scene terms (plus the contact term for refine_with_contact), normalised
    runs: int
    accepted: bool  # objective below the threshold
    # (T_world_object (4, 4), objective) of the hypotheses the observation cannot tell apart, best
    # first (the estimate itself and its kept symmetric twins); empty when twins were not searched
    alternatives: list = field(default_factory=list)
    # (T_world_object, objective) of the twins beyond ``twin_tolerance``, best first: the hypotheses
    # of last resort (ngmodel.downstream tries them only where no kept one leaves a reachable grasp)
    fallbacks: list = field(default_factory=list)
    contact_kept: bool = True  # refine_with_contact: False when the guard returned the start pose


def typical_code(module, codes: torch.Tensor, probe_m: np.ndarray, offset_m: np.ndarray, scale_m: float,
                 bf16: bool | None = None, chunk: int = 32) -> int:
    """Index of the code (of ``codes`` (K, D)) whose object SDF is nearest, in mean |difference|, to
    the per-point median over all K codes at ``probe_m`` (P, 3) object-frame points (metres).

    The object SDF should not depend on the grasp, but a trained decoder leaks some of the hand
    into it, differently per code: on the cracker box one code read ~0 for 5 cm beyond the box's
    end where the median over codes reads the true +17 mm. The median is the consensus shape; its
    nearest code gives that shape at the cost of one code.
    """
    obj = _Objective(module, codes[0], offset_m, scale_m, bf16)
    x = torch.as_tensor(np.asarray(probe_m, float), dtype=torch.float32)[None]
    with torch.no_grad():
        f = torch.cat([obj.sdf(x.expand(len(z), -1, -1), z.detach().float())[..., 0]
                       for z in torch.split(codes, chunk)])  # (K, P)
    return int((f - f.median(0).values).abs().mean(1).argmin())


def twin_flips(axes_o: np.ndarray, centre_m: np.ndarray) -> np.ndarray:
    """(3, 4, 4) object-frame transforms turning the object 180 degrees about each axis (rows of
    ``axes_o`` (3, 3), unit, object frame) through ``centre_m`` (3,): ``T_twin = T_world_object @ F``."""
    a = np.asarray(axes_o, float)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    c = np.asarray(centre_m, float)
    F = np.tile(np.eye(4), (len(a), 1, 1))
    F[:, :3, :3] = 2 * np.einsum("ki,kj->kij", a, a) - np.eye(3)  # rotation by pi about a
    F[:, :3, 3] = c - np.einsum("kij,j->ki", F[:, :3, :3], c)
    return F


def rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle vectors -> (..., 3, 3) rotation matrices (Rodrigues, safe at 0)."""
    theta = w.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    k = w / theta
    K = torch.zeros(*w.shape[:-1], 3, 3, dtype=w.dtype)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - K.transpose(-1, -2)
    t = theta[..., None]
    eye = torch.eye(3, dtype=w.dtype).expand_as(K)
    return eye + torch.sin(t) * K + (1 - torch.cos(t)) * (K @ K)


def euler_grid(step_deg: float) -> np.ndarray:
    """(n, 3, 3) rotations of a yaw / pitch / roll grid with ``step_deg`` spacing (pitch in [-90, 90])."""
    from scipy.spatial.transform import Rotation

    yaw = np.arange(0.0, 360.0, step_deg)
    pitch = np.arange(-90.0, 90.0 + 1e-9, step_deg)
    angles = np.array(list(itertools.product(yaw, pitch, yaw)))
    return Rotation.from_euler("ZYX", angles, degrees=True).as_matrix()


def rest_grid(rest_rotations: np.ndarray, yaw_step_deg: float) -> np.ndarray:
    """(K * n, 3, 3) object-to-world rotations: each resting orientation of ``rest_rotations``
    (K, 3, 3) turned about the world's vertical by every ``yaw_step_deg``."""
    from scipy.spatial.transform import Rotation

    Rz = Rotation.from_euler("z", np.arange(0.0, 360.0, yaw_step_deg)[:, None], degrees=True).as_matrix()
    return np.einsum("yij,kjl->kyil", Rz, np.asarray(rest_rotations, float)).reshape(-1, 3, 3)


def check_cloud(points_w: np.ndarray, object_radius_m: float, min_points: int = 30) -> np.ndarray:
    """The observed cloud as (N, 3) float64, or a clear error for an unusable one."""
    p = np.asarray(points_w, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise NgModelError(f"observed cloud has shape {p.shape}; expected (N, 3) points in metres")
    if len(p) < min_points:
        raise NgModelError(f"observed cloud has {len(p)} points; at least {min_points} are needed for a pose")
    if not np.isfinite(p).all():
        raise NgModelError("observed cloud has non-finite coordinates")
    extent = float(np.linalg.norm(p.max(0) - p.min(0)))
    if extent > 4 * 2 * object_radius_m or extent < 0.05 * object_radius_m:
        raise NgModelError(f"observed cloud spans {extent:.3f} m but the object's diameter is "
                           f"{2 * object_radius_m:.3f} m: wrong units or not this object?")
    return p


class _Objective:
    """Batched objective over H pose hypotheses: mean |f_o| (+ weight * mean |f_h| at contacts)."""

    def __init__(self, module, z: torch.Tensor, offset_m: np.ndarray, scale_m: float, bf16: bool | None):
        self.module, self.z, self.bf16 = module, z.detach().float(), bf16
        self.offset = torch.as_tensor(offset_m, dtype=torch.float32)
        self.scale = float(scale_m)
        self.scene: _SceneTerms | None = None  # the table and silhouette terms, when the scene is known
        for p in module.parameters():
            p.requires_grad_(False)
        module.eval()

    def sdf(self, x_o: torch.Tensor, z: torch.Tensor | None = None) -> torch.Tensor:
        """(H, n, 2) predicted SDFs at object-frame points (H, n, 3) in metres, with the objective's
        code or one code per hypothesis (``z`` (H, d))."""
        xn = (x_o - self.offset) / self.scale
        z = self.z[None].expand(len(xn), -1) if z is None else z
        with autocast_bf16(flag=self.bf16):
            return self.module(z, xn).float()

    def outside(self, x_o: torch.Tensor, radius: float) -> torch.Tensor:
        """(H,) mean distance (normalised) of points beyond ``radius`` of the normalised frame's origin:
        the decoder was trained inside the unit ball only, and may read ~0 anywhere outside it."""
        xn = (x_o - self.offset) / self.scale
        return torch.relu(xn.norm(dim=-1) - radius).mean(-1)


def planar_pose(R0: torch.Tensor, u0: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The poses (R (H, 3, 3), u (H, 3)) of H hypotheses ``(R0, u0)`` moved along the table: turned by
    ``p[:, 0]`` radians about the world's vertical through the cloud's centroid and shifted by
    ``p[:, 1:3]`` metres along the world's x and y (``p`` (H, 3)). With ``x_o = R (x_w - c) + u``, a
    world motion ``x_w -> Rz (x_w - c) + c + d`` of the object gives ``R = R0 Rz^T``, ``u = u0 - R d``."""
    cos, sin = torch.cos(p[:, 0]), torch.sin(p[:, 0])
    zero, one = torch.zeros_like(cos), torch.ones_like(cos)
    rz_t = torch.stack([torch.stack([cos, sin, zero], -1), torch.stack([-sin, cos, zero], -1),
                        torch.stack([zero, zero, one], -1)], -2)  # Rz(theta) transposed, (H, 3, 3)
    R = R0 @ rz_t
    d = torch.cat([p[:, 1:3], zero[:, None]], -1)
    return R, u0 - torch.einsum("hij,hj->hi", R, d)


def _optimise(obj: _Objective, R0: torch.Tensor, u0: torch.Tensor, xc: torch.Tensor, iterations: int, lr: float,
              xg: torch.Tensor | None = None, w_contact: float = 0.0, domain: float = 0.9, planar: bool = False):
    """Adam on (rotation vector, u) for H hypotheses, or with ``planar`` on (yaw, x, y) along the table
    only (:func:`planar_pose`); returns R (H,3,3), u (H,3), objective (H,)."""
    H = len(R0)
    if planar:
        p = torch.zeros(H, 3, requires_grad=True)
        params = [p]

        def pose():
            return planar_pose(R0, u0, p)
    else:
        w = torch.zeros(H, 3, requires_grad=True)
        u = u0.clone().requires_grad_(True)
        params = [w, u]

        def pose():
            return rotvec_to_matrix(w) @ R0, u
    opt = torch.optim.Adam(params, lr=lr)
    # Adam moves each parameter by about lr per step: decay lr x0.1 at 50 % and 80 % so the last steps
    # are sub-millimetre (translation in metres, rotation in radians)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[max(1, iterations // 2), max(2, iterations * 4 // 5)],
                                                 gamma=0.1)

    def value():
        R, u = pose()
        return _value(obj, R, u, xc, domain, xg, w_contact), R, u

    for _ in range(iterations):
        f, _, _ = value()
        opt.zero_grad(set_to_none=True)
        f.sum().backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        f, R, u = value()
    return R.detach(), u.detach(), f.detach()


def _value(obj: _Objective, R: torch.Tensor, u: torch.Tensor, xc: torch.Tensor, domain: float,
           xg: torch.Tensor | None = None, w_contact: float = 0.0) -> torch.Tensor:
    """(H,) objective of H poses (R (H, 3, 3), u (H, 3)) over the centred cloud ``xc``: mean |f_o| plus
    the out-of-domain penalty, plus the scene terms (``obj.scene``, where set), plus ``w_contact`` x mean |f_h| at the contact points ``xg``."""
    H = len(R)
    xo = torch.einsum("hij,hnj->hni", R, xc[None].expand(H, -1, -1)) + u[:, None]
    f = obj.sdf(xo)[..., 0].abs().mean(1) + obj.outside(xo, domain)
    if obj.scene is not None:
        f = f + obj.scene.penalty(R, u)
    if xg is not None and len(xg) and w_contact > 0:
        xgo = torch.einsum("hij,hnj->hni", R, xg[None].expand(H, -1, -1)) + u[:, None]
        f = f + w_contact * obj.sdf(xgo)[..., 1].abs().mean(1)
    return f


def _to_T(R: np.ndarray, u: np.ndarray, c: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = c - R.T @ u
    return T


def _from_T(T_world_object: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = T_world_object[:3, :3].T
    return R, R @ (c - T_world_object[:3, 3])


def _objective(module, z: torch.Tensor, offset_m: np.ndarray, scale_m: float, conf: PoseConf,
               scene: Scene | None, points_w: np.ndarray, cen: np.ndarray) -> _Objective:
    """The objective with code ``z``, and the scene terms of ``scene`` (if given) about the centroid ``cen``."""
    obj = _Objective(module, z, offset_m, scale_m, conf.bf16)
    if scene is not None and (conf.table_weight > 0 or conf.silhouette_weight > 0):
        obj.scene = _SceneTerms(scene, points_w, cen, conf, scale_m, np.random.default_rng([conf.seed, 5]))
    return obj


def _observed(points_w: np.ndarray, radius_m: float, conf: PoseConf, rng: np.random.Generator):
    """The checked cloud, subsampled to ``max_points``: its centroid (3,) and centred points (n, 3)."""
    p = check_cloud(points_w, radius_m)
    if len(p) > conf.max_points:
        p = p[rng.choice(len(p), conf.max_points, replace=False)]
    cen = p.mean(0)
    return cen, torch.as_tensor(p - cen, dtype=torch.float32)


def estimate_baseline(module, z: torch.Tensor, points_w: np.ndarray, offset_m: np.ndarray, scale_m: float,
                      centre_m: np.ndarray, radius_m: float, conf: PoseConf | None = None,
                      rng: np.random.Generator | None = None, view_dir: np.ndarray | None = None,
                      axes_o: np.ndarray | None = None, scene: Scene | None = None,
                      rest_rotations: np.ndarray | None = None) -> PoseEstimate:
    """The baseline pose: the paper's (object SDF only) without ``scene``; with it, the scene terms
    join the objective and, with ``rest_rotations``, the starts are resting orientations. ``centre_m``: the object's centre in its frame;
    ``view_dir``: unit direction from the camera towards the cloud (world), for ``depth_shifts``;
    ``axes_o``: (3, 3) rows, the object's principal axes (object frame) for the twins (default: the
    frame's own axes); ``scene``: the table and camera, for the scene terms (None: the object SDF
    alone, as the paper); ``rest_rotations``: (K, 3, 3) the object's resting orientations (object to
    world), for ``init="rest"``."""
    c = conf or PoseConf()
    rng = rng if rng is not None else np.random.default_rng(c.seed)
    cen, xc = _observed(points_w, radius_m, c, rng)
    obj = _objective(module, z, offset_m, scale_m, c, scene, points_w, cen)
    init = c.init
    if init == "auto":
        init = "rest" if rest_rotations is not None and scene is not None and scene.table_z_m is not None else "grid"
    if init == "grid":
        rot = torch.as_tensor(euler_grid(c.grid_deg), dtype=torch.float32)
    elif init == "rest":
        if rest_rotations is None or scene is None or scene.table_z_m is None:
            raise NgModelError("pose.init=rest needs the object's resting orientations and the table's height")
        rot = torch.as_tensor(rest_grid(rest_rotations, c.rest_yaw_deg), dtype=torch.float32).transpose(1, 2)
    else:
        raise NgModelError(f"pose.init={c.init!r}: expected 'grid', 'rest' or 'auto'")
    shifts = [0.0] if view_dir is None else list(c.depth_shifts) or [0.0]
    v = torch.zeros(3) if view_dir is None else torch.as_tensor(view_dir / np.linalg.norm(view_dir), dtype=torch.float32)
    centre = torch.as_tensor(centre_m, dtype=torch.float32)
    grid = rot.repeat(len(shifts), 1, 1)  # (S * G, 3, 3): every rotation at every shift
    # the object's centre at c + s r v in the world  =>  u = centre - R (s r v)
    u_grid = torch.cat([centre - torch.einsum("gij,j->gi", rot, s * radius_m * v) for s in shifts])
    if init == "rest":  # each start stands on the table: lower (or raise) it by its lowest point's height
        pts = torch.as_tensor(np.asarray(scene.object_points_m, float), dtype=torch.float32)
        low = _centred_world(grid, u_grid, pts)[..., 2].min(-1).values
        dz = float(scene.table_z_m - cen[2]) - low
        u_grid = u_grid - grid[:, :, 2] * dz[:, None]  # u - R (dz e_z)
    xg = xc[torch.as_tensor(rng.choice(len(xc), min(c.grid_points, len(xc)), replace=False))]
    with torch.no_grad():  # score the grid
        scores = torch.cat([_value(obj, grid[s:s + 64], u_grid[s:s + 64], xg, c.domain_radius)
                            for s in range(0, len(grid), 64)])
    top = torch.argsort(scores)[:c.top_k].numpy()
    order = rng.permutation(top)
    best = None
    runs = 0
    for k in order[:c.restarts]:
        runs += 1
        R, u, f = _optimise(obj, grid[k:k + 1], u_grid[k:k + 1], xc, c.iterations, c.lr, domain=c.domain_radius)
        if best is None or float(f[0]) < best[2]:
            best = (R[0].numpy().astype(float), u[0].numpy().astype(float), float(f[0]))
        if best[2] < c.threshold:
            break
    R, u, f = best
    if not np.isfinite(f):
        raise NgModelError(f"pose objective is {f}: the decoder returns non-finite values at the observed points "
                           "(a diverged checkpoint?)")
    if not c.twins:
        return PoseEstimate(_to_T(R, u, cen), f, runs, f < c.threshold)
    alternatives, fallbacks = _twins(obj, R, u, f, cen, xc, np.eye(3) if axes_o is None else axes_o, centre_m, c)
    T, f = alternatives[0]
    return PoseEstimate(T, f, runs, f < c.threshold, alternatives, fallbacks)


def _twins(obj: _Objective, R: np.ndarray, u: np.ndarray, f: float, cen: np.ndarray, xc: torch.Tensor,
           axes_o: np.ndarray, centre_m: np.ndarray, c: PoseConf) -> list:
    """The estimate (R, u) and its three 180-degree twins, the twins refined for ``twin_iterations``
    (where that lowers their objective), as two lists of (T_world_object, objective), best first:
    those within ``twin_tolerance`` x the best objective, and the rest."""
    F = twin_flips(axes_o, centre_m)  # x_o' = F x_o for T' = T F (F is its own inverse)
    R_tw = np.einsum("kij,jl->kil", F[:, :3, :3], R)
    u_tw = np.einsum("kij,j->ki", F[:, :3, :3], u) + F[:, :3, 3]
    R0, u0 = torch.as_tensor(R_tw, dtype=torch.float32), torch.as_tensor(u_tw, dtype=torch.float32)
    with torch.no_grad():
        f_0 = _value(obj, R0, u0, xc, c.domain_radius)  # as turned
    R_t, u_t, f_t = _optimise(obj, R0, u0, xc, c.twin_iterations, c.twin_lr_factor * c.lr, domain=c.domain_radius)
    worse = f_t > f_0  # Adam's first steps (about lr each) can leave an exact twin's optimum: keep it then
    R_t[worse], u_t[worse], f_t[worse] = R0[worse], u0[worse], f_0[worse]
    hyps = [(_to_T(R, u, cen), f)] + [(_to_T(R_t[k].numpy().astype(float), u_t[k].numpy().astype(float), cen), float(f_t[k]))
                                      for k in range(len(F))]
    hyps.sort(key=lambda h: h[1])
    bound = c.twin_tolerance * hyps[0][1]
    return [h for h in hyps if h[1] <= bound], [h for h in hyps if h[1] > bound]


def contact_points_world(contact_map: np.ndarray, object_points_m: np.ndarray, T_world_object: np.ndarray,
                         conf: PoseConf) -> np.ndarray:
    """(L, 3) world points of a grasp's contact region: the object points of its ``contact_points``
    highest contact-map values above ``contact_min_phi``, moved by ``T_world_object``."""
    order = np.argsort(-np.asarray(contact_map))[:conf.contact_points]
    order = order[np.asarray(contact_map)[order] >= conf.contact_min_phi]
    pts = np.asarray(object_points_m)[order]
    return pts @ T_world_object[:3, :3].T + T_world_object[:3, 3]


def match_contacts(contacts_w: np.ndarray, points_w: np.ndarray, radius_m: float) -> np.ndarray:
    """Observed points nearest to each contact point, keeping those within ``radius_m`` (unique)."""
    from scipy.spatial import cKDTree

    if len(contacts_w) == 0:
        return np.zeros((0, 3))
    d, i = cKDTree(points_w).query(contacts_w)
    return points_w[np.unique(i[d <= radius_m])]


def refine_with_contact(module, z_grasp: torch.Tensor, points_w: np.ndarray, matched_w: np.ndarray,
                        start: PoseEstimate, offset_m: np.ndarray, scale_m: float, radius_m: float,
                        conf: PoseConf | None = None, rng: np.random.Generator | None = None,
                        scene: Scene | None = None) -> PoseEstimate:
    """Refine ``start`` with the hand-SDF term at the matched contact points (paper eq. 6); with
    ``scene``, the scene terms stay in the objective (and in the guard's object term)."""
    c = conf or PoseConf()
    rng = rng if rng is not None else np.random.default_rng(c.seed)
    cen, xc = _observed(points_w, radius_m, c, rng)
    R0, u0 = _from_T(start.T_world_object, cen)
    obj = _objective(module, z_grasp, offset_m, scale_m, c, scene, points_w, cen)
    xg = torch.as_tensor(np.asarray(matched_w, float).reshape(-1, 3) - cen, dtype=torch.float32)
    R0t, u0t = torch.as_tensor(R0[None], dtype=torch.float32), torch.as_tensor(u0[None], dtype=torch.float32)
    R, u, f = _optimise(obj, R0t, u0t, xc, c.contact_iterations, c.lr * 0.25, xg, c.contact_weight, c.domain_radius,
                        planar=c.contact_planar)
    T = _to_T(R[0].numpy().astype(float), u[0].numpy().astype(float), cen)
    if c.contact_guard > 0:  # the object and scene terms without the hand term, before and after, same code
        with torch.no_grad():
            f_start, f_end = (float(_value(obj, Rk, uk, xc, c.domain_radius)[0]) for Rk, uk in ((R0t, u0t), (R, u)))
        if f_end > c.contact_guard * f_start:
            return PoseEstimate(start.T_world_object.copy(), float(f[0]), 1, float(f[0]) < c.threshold,
                                contact_kept=False)
    return PoseEstimate(T, float(f[0]), 1, float(f[0]) < c.threshold)


def snap_to_rest(T_world_object: np.ndarray, rest_rotations: np.ndarray, centre_m: np.ndarray) -> np.ndarray:
    """``T_world_object`` turned to the nearest resting orientation: one of ``rest_rotations``
    ((K, 3, 3), object to world, the object's stable poses on a table), turned about the world's
    vertical by the yaw that brings it closest. The object's centre (``centre_m``, object frame)
    keeps its world position; :func:`rest_on_table` then sets the height.

    An object standing on a table rests on one of its faces: the orientations it can have are its
    stable poses, turned about the vertical. A fit to a single view leaves it tilted by 10-20 degrees
    (on the demo model, the median), which lifts its centre by centimetres and turns the grasp.
    """
    T = np.array(T_world_object, float)
    R = T[:3, :3]
    best, best_angle = None, np.inf
    for Rk in np.asarray(rest_rotations, float):
        M = R @ Rk.T  # = Rz(yaw) for a perfect match
        yaw = np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
        c, s = np.cos(yaw), np.sin(yaw)
        Rs = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ Rk
        angle = np.arccos(np.clip((np.trace(Rs.T @ R) - 1) / 2, -1.0, 1.0))
        if angle < best_angle:
            best, best_angle = Rs, angle
    centre_w = R @ np.asarray(centre_m, float) + T[:3, 3]
    T[:3, :3] = best
    T[:3, 3] = centre_w - best @ np.asarray(centre_m, float)
    return T


def rest_on_table(T_world_object: np.ndarray, object_points_m: np.ndarray, table_z_m: float = 0.0) -> np.ndarray:
    """``T_world_object`` moved along the world z axis so that the object's lowest point (of
    ``object_points_m``, (N, 3) in the object frame, metres) lies on the table plane z = ``table_z_m``.

    A single view sees the object's top and near side only, so a fit to the cloud leaves its height
    free by a few millimetres (and floats it when the rotation is wrong); the robot knows where its
    table is, and an object standing on it touches it. Rotation and x, y are kept.
    """
    T = np.array(T_world_object, float)
    lowest = float((np.asarray(object_points_m) @ T[:3, :3].T + T[:3, 3])[:, 2].min())
    T[2, 3] += table_z_m - lowest
    return T


def pose_errors(T_est: np.ndarray, T_true: np.ndarray, object_points_m: np.ndarray, centre_m: np.ndarray,
                region: np.ndarray | None = None) -> dict:
    """Rotation error (deg), centre translation error (mm), ADD and ADD-S (mm) of a pose estimate.

    ``region`` ((N,) bool over ``object_points_m``), the executed grasp's contact region, adds the error
    where the hand meets the object: ``region_add_mm``, the mean distance of the region's points under the
    estimate from where they truly are, and ``region_adds_mm``, the mean distance of the region's points
    under the estimate from the true object's nearest point (0 where a symmetric twin puts some surface
    where the hand expects it)."""
    from scipy.spatial import cKDTree

    dR = T_est[:3, :3] @ T_true[:3, :3].T
    rot = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
    ce = T_est[:3, :3] @ centre_m + T_est[:3, 3]
    ct = T_true[:3, :3] @ centre_m + T_true[:3, 3]
    pe = object_points_m @ T_est[:3, :3].T + T_est[:3, 3]
    pt = object_points_m @ T_true[:3, :3].T + T_true[:3, 3]
    add = float(np.linalg.norm(pe - pt, axis=1).mean())
    adds = float(cKDTree(pe).query(pt)[0].mean())
    out = {"rotation_deg": rot, "translation_mm": 1e3 * float(np.linalg.norm(ce - ct)), "add_mm": 1e3 * add,
           "adds_mm": 1e3 * adds}
    if region is not None and np.any(region):
        out["region_add_mm"] = 1e3 * float(np.linalg.norm(pe[region] - pt[region], axis=1).mean())
        out["region_adds_mm"] = 1e3 * float(cKDTree(pt).query(pe[region])[0].mean())
    return out


def contact_region(phi: np.ndarray, threshold: float = 0.5, least: int = 16) -> np.ndarray:
    """(N,) bool: the object points of one grasp's contact map ``phi`` (N,) in [0, 1] at or above
    ``threshold``; where fewer than ``least`` are, the ``least`` highest (a light touch still has a region)."""
    phi = np.asarray(phi, float)
    region = phi >= threshold
    if region.sum() < least:
        region = np.zeros(len(phi), bool)
        region[np.argsort(-phi, kind="stable")[:least]] = True
    return region
