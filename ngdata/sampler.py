"""A GraspIt-like grasp sampler: candidate palm poses, approach, auto-grasp, contacts, quality.

Everything here is pure array code over batches of candidates and an explicit ``rng`` (NumPy, and
the Warp kernels of :mod:`ngdata.closing` and :mod:`ngdata.sdfgrid`):

1. :func:`candidate_poses` draws palm poses around the object: approach directions along the inward
   normal of surface points (with a small tilt) plus a share from a sphere aimed at the centre,
   a roll about the approach axis, and the hand's pre-shape joints. :class:`ApproachProposal`
   (``sampler.adapt_floor``: the human hand by default) draws them more often from the approach
   classes that have been accepted more often so far.
2. :func:`approach` moves each hand along its approach axis until first contact (sphere tracing on
   the object's signed-distance grid: a step never exceeds the smallest clearance), then backs
   off by a random standoff.
3. :func:`auto_grasp` closes every finger along its synergy, GraspIt's autoGrasp: a link that
   touches stops the joints that move it, distal joints keep closing until they touch or reach
   a limit. Steps are conservative (clearance / fastest point speed), so links stop at contact;
   a step's array work is one kernel (:class:`ngdata.closing.FingerSet`).
4. :func:`evaluate` checks the closed grasps exactly (the mesh's exact signed distance on the
   full hand samples): penetration, contacts (one per touching link), palm-only grasps, and force
   closure (the origin strictly inside the wrench space: epsilon > 0). The Ferrari-Canny epsilon
   and the wrench-space volume need the 6-D hull, the sampler's costliest step; they are computed
   only for the grasps that need them (:func:`fill_quality`: the selected; :func:`fill_top_quality`
   where a ranking by epsilon needs them: a cheap upper bound first, a hull only where the bound
   cannot rule a grasp out of the top share).
"""

from __future__ import annotations

import heapq
import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ngdata.closing import FingerSet
from ngdata.errors import NgDataError
from ngdata.quality import epsilon_upper_bound, force_closure, grasp_quality

log = logging.getLogger(__name__)

REJECT_REASONS = (
    "collision_at_start",  # the hand intersects the object before approaching
    "no_contact_on_approach",  # the approach passed the object without touching it
    "penetration",  # the closed hand penetrates the object more than the tolerance
    "too_few_contacts",  # fewer than min_contacts touching links
    "palm_only",  # only palm links touch
    "not_force_closure",  # epsilon = 0
)


@dataclass
class SamplerSettings:
    """Settings of the sampler (``sampler.*`` in the Hydra config)."""

    batch: int = 256  # candidates evaluated together
    max_candidates: int = 20000  # give up after this many candidates
    accept_factor: float = 4.0  # stop once accepted >= accept_factor x requested grasps
    surface_share: float = 0.8  # share of approaches along surface normals (rest: from a sphere)
    tilt_deg: float = 20.0  # random tilt of surface approaches away from the normal
    standoff_max_m: float = 0.005  # back-off after first contact, uniform in [0, this]
    antipodal_share: float = 0.7  # parallel jaws: share of surface approaches set up antipodally
    approach_points: int = 2048  # hand samples used while approaching and closing
    eval_points: int = 2048  # hand samples for the exact final check
    grid_spacing_m: float = 0.002  # object SDF grid spacing (fast path)
    contact_tol_m: float = 0.001  # a link touches when its clearance is below this
    contact_dist_m: float = 0.003  # final contacts: hand samples within this of the object
    penetration_tol_m: float = 0.002  # reject grasps penetrating deeper than this
    close_iters: int = 120  # auto-grasp iterations
    close_min_step: float = 0.004  # smallest synergy step (rad or m per unit rate)
    close_max_step: float = 0.2  # largest synergy step
    min_contacts: int = 2  # touching links needed
    contact_spacing_m: float = 0.01  # contacts of one link are at least this far apart (patches)
    max_contacts_per_link: int = 2
    friction: float = 0.8  # Coulomb friction coefficient (rubber pads on cardboard/plastic)
    cone_edges: int = 8
    soft_contacts: bool = True  # soft-finger contacts (torsional friction)
    torsion_m: float = 0.005  # soft-contact torsion radius, metres
    select_balanced: bool = True  # selection prefers grasps that pass the static squeeze test
    balanced_factor: float = 1.0  # with select_balanced: sample on (within max_candidates) until this
    # x n accepted grasps pass the squeeze test, so that a pair whose balanced grasps are rare (the
    # heavy bleach bottle) still selects from them
    squeeze_force_n: float = 20.0  # normal force per pushing link in that test (newtons)
    quality_share: dict[str, float] = field(default_factory=lambda: {
        "fetch": 1.0, "panda": 1.0, "barrett": 1.0, "allegro": 1.0, "human": 0.25})  # per hand: the
    # selection prefers this top share by epsilon of the balanced grasps (1: no preference; hands not
    # named: 1), and sampling goes on until balanced_factor x n / share grasps are balanced. The
    # human hand's held rate follows its epsilon (docs/grasps.md); GraspIt's planner, which
    # optimises quality, likewise keeps the best grasps it finds
    seat_max_m: dict[str, float] = field(default_factory=lambda: {"human": 0.01, "allegro": 0.01})  # per hand
    # (hands not named: no seat test; add one with a leading +: +sampler.seat_max_m.barrett=0.01): with
    # select_balanced and physics on, the top quality_share by epsilon of the accepted grasps are
    # seated in PyBullet (the physics check's gravity-free squeeze alone),
    # those whose object moves less than this are selected first, and sampling goes on until
    # balanced_factor x n are seated. The human hand's balanced grasps are rare on heavy objects
    # and its squeeze pushes many grasps out of the hand before gravity is applied (docs/grasps.md)
    repose_max_m: dict[str, float] = field(default_factory=lambda: {"human": 0.03})  # per hand with a seat
    # test (hands not named: none): a grasp whose seat test moved the object at least seat_max_m but
    # less than this is re-posed where the object came to in the hand (the hand's pose in the object's
    # frame and its joint values as settled), checked again as sampled grasps are (penetration,
    # contacts, force closure) and seat-tested from there; it is kept, as that new grasp, if it seats.
    # On the cracker box 311 of 677 human grasps that moved 1-5 cm came to rest in the hand, and 272 of
    # those held; most objects that move stay in the hand, pressed into a new grip (docs/grasps.md)
    repose_below_rate: float = 0.12  # re-pose only while fewer than this share of the seat tests so far have
    # seated as sampled (after repose_after tests; 1 with 0: always). Re-posing on every object took the
    # human pairs 0.43-1.25x the time (the cracker box 0.43-0.58x) with epsilon medians up to 17 % lower
    # and the bleach bottle's held rate 75 -> 68 %; at 0.12 only the cracker box (7.9 % seated as sampled,
    # the others 19-49 %) re-poses (docs/results.md, "Re-posed grasps")
    repose_after: int = 50  # seat tests before re-posing can start (repose_below_rate 1 with 0: always)
    seat_order: dict[str, str] = field(default_factory=lambda: {"allegro": "diverse"})  # per hand with a
    # seat test (hands not named:
    # "epsilon"): the order the seat test works through the accepted grasps: "epsilon", best first
    # (within the top quality_share), or "diverse", farthest-point order continuing from the grasps
    # seated so far, so that the seated grasps the selection takes first are spread out. The Allegro's
    # seven pairs held 80-100 % this way (77-88 % without a seat test, whose spread they keep; in epsilon
    # order 95-100 %, but the palms' spread fell by a third; docs/results.md, "The Allegro's seat test")
    repose_rounds: int = 3  # re-posings of one sampled grasp at most: a re-posed grasp whose own seat test
    # moves it again (by seat_max_m to repose_max_m) is re-posed again while rounds are left. On the cracker
    # box 3 rounds needed 173 seat tests for 60 seated human grasps where 1 needed 248 (0.83x the time, the
    # epsilon median 0.094 instead of 0.101; docs/results.md, "Friction anchors")
    repose_keep_top: bool = False  # keep a re-posed grasp only while its epsilon is within the top
    # quality_share the seat tests are drawn from: the cracker box's human pair then took 169 s instead of
    # 99 s, for an epsilon median of 0.104 instead of 0.101 (measured, not the default; docs/results.md)
    adapt_floor: dict[str, float] = field(default_factory=lambda: {"human": 0.1})  # per hand (hands not
    # named: 1, no adaptation): candidates are drawn more often from the approach classes (ApproachProposal)
    # that have been accepted more often so far; a class's weight is its smoothed acceptance rate, never
    # below this share of the best class's. The human hand accepts 6-15 % of its candidates, and most of
    # its rejections come from a few classes (on the cracker box, 0.8 % from the large faces against 14 %)
    adapt_oversample: int = 4  # with adaptation: each batch is chosen among this many x batch base candidates
    adapt_prior: float = 20.0  # with adaptation: pseudo-candidates at the overall rate in every class's rate
    adapt_reward: str = "accepted"  # with adaptation, what a class's rate counts: "accepted" grasps, or
    # "seated": where the hand has a seat test (seat_max_m), its seated grasps once any has seated (the
    # human pairs 1.0-1.46x faster instead of 1.0-1.39x, but the selected grasps cover fewer approach
    # classes: measured, not the default; docs/results.md "Adaptive approaches")

    #: Whole-number settings and their least value.
    _COUNTS = {"batch": 1, "max_candidates": 1, "approach_points": 1, "eval_points": 1, "close_iters": 1,
               "min_contacts": 1, "max_contacts_per_link": 1, "cone_edges": 3, "repose_after": 0, "repose_rounds": 1}
    #: Settings that are shares, in [0, 1].
    _SHARES = ("surface_share", "antipodal_share", "repose_below_rate")
    #: Settings that are lengths or factors > 0.
    _POSITIVE = ("accept_factor", "grid_spacing_m", "contact_tol_m", "contact_dist_m", "close_min_step",
                 "close_max_step", "friction", "squeeze_force_n")
    #: Settings that are >= 0.
    _NON_NEGATIVE = ("tilt_deg", "standoff_max_m", "penetration_tol_m", "contact_spacing_m", "torsion_m",
                     "balanced_factor")

    def check(self) -> SamplerSettings:
        """Refuse settings no sampling can run with (``sampler.max_candidates=0``, a negative batch, a share
        outside [0, 1], ...) with one line naming the setting; before any work (``ngdata sample`` and
        ``ngdata build`` call it). The per-hand tables are checked where they are read (hand_quality_share,
        hand_seat_limit, hand_adapt_floor, ...). Returns the settings."""
        def number(key):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating) or not np.isfinite(v):
                raise NgDataError(f"sampler.{key}={v!r}: expected a finite number")
            return v

        for key, low in self._COUNTS.items():
            v = number(key)
            if int(v) != v or v < low:
                raise NgDataError(f"sampler.{key}={v!r}: must be a whole number >= {low}")
        for key in self._SHARES:
            if not 0 <= number(key) <= 1:
                raise NgDataError(f"sampler.{key}={getattr(self, key)!r}: must be a share in [0, 1]")
        for key in self._POSITIVE:
            if number(key) <= 0:
                raise NgDataError(f"sampler.{key}={getattr(self, key)!r}: must be > 0")
        for key in self._NON_NEGATIVE:
            if number(key) < 0:
                raise NgDataError(f"sampler.{key}={getattr(self, key)!r}: must be >= 0")
        if self.close_min_step > self.close_max_step:
            raise NgDataError(f"sampler.close_min_step={self.close_min_step} is above sampler.close_max_step="
                              f"{self.close_max_step}")
        return self


@dataclass
class Grasp:
    """One accepted grasp, in the object frame (metres)."""

    T_base: np.ndarray  # (4, 4) hand base frame in the object frame
    T_palm: np.ndarray  # (4, 4) palm frame in the object frame
    q: np.ndarray  # (dof,)
    contact_points: np.ndarray  # (C, 3) on the object surface
    contact_normals: np.ndarray  # (C, 3) unit, pointing into the object
    contact_links: np.ndarray  # (C,) hand tree link index
    epsilon_l1: float | None  # None until fill_quality (force closure is known: epsilon > 0)
    volume_l1: float | None
    candidate: int  # index of the candidate it came from
    epsilon_linf: float | None = None
    min_sdf_m: float = 0.0  # deepest penetration (negative) or smallest clearance
    squeeze_balanced: bool | None = None  # the static squeeze test (set at selection)
    epsilon_ub: float | None = None  # an upper bound of epsilon_l1 (fill_top_quality)
    seat_m: float | None = None  # how far the gravity-free squeeze moved the object (seat test; None: not
    # run; a failed test stops at the limit, so this is then how far it had got, >= the limit)
    approach_class: int = -1  # its candidate's approach_classes id
    reposed_m: float | None = None  # re-posed after its seat test (sampler.repose_max_m): how far the object
    # had moved from the sampled grasp to this one (None: the grasp as sampled)
    sim_success: bool | None = None  # the physics check's verdict (None: not checked)
    sim_displacement_m: np.ndarray | None = None  # (6,) per gravity direction (NaN: not run)
    sim_settle_m: float | None = None  # how far the check's settle moved the object


@dataclass
class SampleResult:
    grasps: list[Grasp]
    candidates: int
    rejected: Counter = field(default_factory=Counter)
    approach_tried: np.ndarray = field(default_factory=lambda: np.zeros(APPROACH_CLASSES, int))  # per class
    approach_accepted: np.ndarray = field(default_factory=lambda: np.zeros(APPROACH_CLASSES, int))

    @property
    def accepted(self) -> int:
        return len(self.grasps)


def _frames_from_axes(z: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations with third column z (B, 3) and a roll (B,) about it."""
    helper = np.where(np.abs(z[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    x0 = np.cross(helper, z)
    x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
    y0 = np.cross(z, x0)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x = c * x0 + s * y0
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def candidate_poses(obj, hand, n: int, rng: np.random.Generator, settings: SamplerSettings):
    """Palm rotations (n, 3, 3), aim points (n, 3) and pre-shape joint vectors (n, dof).

    Surface approaches come along a (tilted) inward normal with a random roll; the rest from a
    random direction on a sphere aimed at the object's centre. For parallel jaws a share of the
    surface approaches is antipodal: the closing axis joins a surface point to where the inward
    normal leaves the object again (if the jaws can span it), the approach is perpendicular to it.
    """
    n_surf = int(round(n * settings.surface_share))
    pts, nrm = obj.sample_surface(n_surf, seed=int(rng.integers(2**31)))
    z_surf = -nrm
    if settings.tilt_deg > 0 and n_surf:
        tilt = np.radians(settings.tilt_deg) * np.sqrt(rng.uniform(0, 1, n_surf))
        R = _frames_from_axes(z_surf, rng.uniform(0, 2 * np.pi, n_surf))
        local = np.stack([np.sin(tilt), np.zeros(n_surf), np.cos(tilt)], axis=1)
        z_surf = np.einsum("bij,bj->bi", R, local)
    d = rng.normal(size=(n - n_surf, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    z = np.concatenate([z_surf, -d])
    aim = np.concatenate([pts, np.zeros((n - n_surf, 3))])
    R = _frames_from_axes(z, rng.uniform(0, 2 * np.pi, n))
    if hand.spec.parallel_jaw and n_surf:
        k = int(round(n_surf * settings.antipodal_share))
        R_a, aim_a, ok = _antipodal_frames(obj, pts[:k], nrm[:k], _max_aperture(hand), rng)
        R[:k][ok], aim[:k][ok] = R_a[ok], aim_a[ok]
    q = np.tile(hand.q_open, (n, 1))
    for joint, (lo, hi) in hand.spec.preshape_range.items():
        j = hand.joint_names.index(joint)
        q[:, j] = rng.uniform(max(lo, hand.lower[j]), min(hi, hand.upper[j]), n)
    return R, aim, q


#: Approach classes (:func:`approach_classes`): 3 principal axes x 2 signs x 3 roll axes (12 occur).
APPROACH_CLASSES = 18
ADAPT_REWARDS = ("accepted", "seated")


def approach_classes(R_palm: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(B,) class ids in [0, APPROACH_CLASSES) of palm rotations (B, 3, 3) in the object frame.

    ``axes`` (3, 3): the object's principal axes as rows. A class is the axis nearest the approach
    (the palm's z), the approach's sign along it, and which of the two other axes the palm's y is
    nearest: on a box, which face the hand comes at and which way its fingers lie across it.
    """
    z = np.asarray(R_palm)[:, :, 2] @ axes.T  # (B, 3) components along the principal axes
    y = np.abs(np.asarray(R_palm)[:, :, 1] @ axes.T)
    rows = np.arange(len(z))
    a = np.argmax(np.abs(z), axis=1)
    sign = (z[rows, a] > 0).astype(int)
    y[rows, a] = -1.0  # the roll axis is one of the other two
    return a * 6 + sign * 3 + np.argmax(y, axis=1)


def hand_adapt_floor(settings: SamplerSettings, hand_name: str) -> float:
    """The hand's ``sampler.adapt_floor`` (1: no adaptation); a clear error if out of (0, 1]."""
    for name, floor in settings.adapt_floor.items():
        if not (np.isfinite(floor) and 0 < floor <= 1):
            raise NgDataError(f"sampler.adapt_floor.{name}={floor}: must be in (0, 1] (1: no adaptation)")
    if not (isinstance(settings.adapt_oversample, int) and settings.adapt_oversample >= 1):
        raise NgDataError(f"sampler.adapt_oversample={settings.adapt_oversample!r}: must be a whole number >= 1")
    if not (np.isfinite(settings.adapt_prior) and settings.adapt_prior > 0):
        raise NgDataError(f"sampler.adapt_prior={settings.adapt_prior}: must be a number of candidates > 0")
    if settings.adapt_reward not in ADAPT_REWARDS:
        raise NgDataError(f"sampler.adapt_reward={settings.adapt_reward!r}: must be one of {', '.join(ADAPT_REWARDS)}")
    return float(settings.adapt_floor.get(hand_name, 1.0))


class ApproachProposal:
    """Candidate poses drawn where the hand has been accepted before (a cross-entropy-like search).

    With ``floor`` 1 this is :func:`candidate_poses` itself (the same draws from ``rng``). Below 1,
    once a batch has been accepted, each batch is chosen among ``oversample`` x batch candidates of
    :func:`candidate_poses`, without replacement, with probability proportional to the weight of its
    :func:`approach_classes` class: the class's success rate so far (successes per candidate tried),
    smoothed by ``prior`` pseudo-candidates at the overall rate, and never below ``floor`` x the best
    class's weight, so that every class keeps being tried (the selection's diversity needs the rare
    ones too). The successes are the accepted grasps, or ``seated`` (per class) once that is set and
    not all zero. The roll, tilt, standoff and pre-shape within a class stay those of the base
    proposal.
    """

    def __init__(self, axes: np.ndarray, floor: float = 1.0, oversample: int = 4, prior: float = 20.0):
        self.axes, self.floor, self.oversample, self.prior = np.asarray(axes, float), floor, oversample, prior
        self.tried = np.zeros(APPROACH_CLASSES, int)
        self.accepted = np.zeros(APPROACH_CLASSES, int)
        self.seated: np.ndarray | None = None  # (APPROACH_CLASSES,) seated grasps per class, if counted

    def successes(self) -> np.ndarray:
        """(APPROACH_CLASSES,) what the weights count: ``seated`` once any has seated, else ``accepted``."""
        return self.seated if self.seated is not None and self.seated.sum() > 0 else self.accepted

    def weights(self) -> np.ndarray | None:
        """(APPROACH_CLASSES,) the classes' weights, or None while nothing has succeeded (or without
        adaptation)."""
        success = self.successes()
        if self.floor >= 1 or success.sum() == 0:
            return None
        overall = success.sum() / self.tried.sum()
        rate = (success + self.prior * overall) / (self.tried + self.prior)
        return np.maximum(rate, self.floor * rate.max())

    def draw(self, obj, hand, n: int, rng: np.random.Generator, settings: SamplerSettings):
        """Palm rotations (n, 3, 3), aim points (n, 3), pre-shapes (n, dof) and classes (n,)."""
        w = self.weights()
        if w is None:
            R, aim, q = candidate_poses(obj, hand, n, rng, settings)
            return R, aim, q, approach_classes(R, self.axes)
        R, aim, q = candidate_poses(obj, hand, self.oversample * n, rng, settings)
        cls = approach_classes(R, self.axes)
        keys = np.log(w[cls]) + rng.gumbel(size=len(cls))  # Gumbel top-n: weighted, without replacement
        pick = np.sort(np.argsort(-keys, kind="stable")[:n])
        return R[pick], aim[pick], q[pick], cls[pick]

    def update(self, cls: np.ndarray, accepted: np.ndarray) -> None:
        """Count a batch: classes (n,) and whether each candidate was accepted (n,) bool."""
        np.add.at(self.tried, cls, 1)
        np.add.at(self.accepted, cls, np.asarray(accepted, int))


def _max_aperture(hand) -> float:
    """Widest gap between a parallel jaw's fingers (metres), from the pre-shape range."""
    joint, (lo, hi) = next(iter(hand.spec.preshape_range.items()))
    j = hand.joint_names.index(joint)
    return 2.0 * min(hi, hand.upper[j])


def _antipodal_frames(obj, pts, nrm, max_width: float, rng):
    """Palm frames whose closing axis (+y) joins each point to the far side along its inward normal."""
    hits, ray_idx, _ = obj.mesh.ray.intersects_location(pts - 1e-5 * nrm, -nrm, multiple_hits=False)
    far = np.full_like(pts, np.nan)
    far[ray_idx] = hits
    width = np.linalg.norm(far - pts, axis=1)
    ok = np.isfinite(width) & (width < 0.95 * max_width) & (width > 1e-3)
    y = -nrm
    helper = np.where(np.abs(y[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    z0 = np.cross(y, helper)
    z0 /= np.linalg.norm(z0, axis=1, keepdims=True)
    x0 = np.cross(y, z0)
    a = rng.uniform(0, 2 * np.pi, len(pts))[:, None]
    z = np.cos(a) * z0 + np.sin(a) * x0  # approach: any direction perpendicular to the closing axis
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=-1)
    aim = np.where(ok[:, None], 0.5 * (pts + np.nan_to_num(far)), pts)
    return R, aim, ok


def _palm_to_base(hand, R_palm: np.ndarray, c_palm: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(R_palm), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R_palm, c_palm
    return T @ np.linalg.inv(hand.T_base_palm)


def approach(grid, hand_coarse, R_palm, aim, q, obj_radius: float, settings: SamplerSettings, rng):
    """Move each hand along its approach axis until first contact, then back off a standoff.

    Returns palm origins (B, 3) and a status array: 0 ok, 1 collision at start, 2 missed.
    """
    B = len(R_palm)
    local = hand_coarse.pose(np.linalg.inv(hand_coarse.T_base_palm), q).points  # (B, N, 3) palm frame
    fwd = local[..., 2].max(axis=1)  # how far the hand reaches ahead of the palm
    z = R_palm[:, :, 2]
    start_back = 2 * obj_radius + fwd + 0.02
    c0 = aim - z * start_back[:, None]
    world0 = (local @ R_palm.transpose(0, 2, 1) + c0[:, None]).astype(np.float32)  # float32 like the grid
    s = np.zeros(B)
    status = np.zeros(B, np.int8)
    d0 = grid(world0).min(axis=1)
    status[d0 < 0] = 1
    live = status == 0
    s_max = start_back + 2 * obj_radius
    for _ in range(200):
        if not live.any():
            break
        idx = np.flatnonzero(live)
        d = grid(world0[idx] + (s[idx, None] * z[idx]).astype(np.float32)[:, None]).min(axis=1)
        touching = d <= settings.contact_tol_m
        s[idx] += np.where(touching, 0.0, np.maximum(d - 0.5 * settings.contact_tol_m, 1e-4))
        missed = s[idx] > s_max[idx]
        status[idx[missed & ~touching]] = 2
        live[idx[touching | missed]] = False
    status[live] = 2  # still not touching after all iterations
    s = s - rng.uniform(0, settings.standoff_max_m, B)
    return c0 + s[:, None] * z, status


def auto_grasp(grid, hand_coarse, T_base: np.ndarray, q_pre: np.ndarray, settings: SamplerSettings,
               use_numpy: bool = False):
    """Close every finger along its synergy until its links touch (GraspIt's autoGrasp).

    Returns per-finger joint vectors (F, B, dof); for hands whose fingers have disjoint joints they
    combine into one vector (:func:`combine_fingers`). Fingers with joints of their own close in
    one loop, each at its own pace (the same joint values as closing them one after another, in a
    fifth of the kinematics for the human hand); fingers that share a joint (parallel jaws) close
    one after the other. ``use_numpy`` runs the NumPy references of the closing kernels.
    """
    names = [f.name for f in hand_coarse.spec.fingers]
    masks = np.array([hand_coarse.synergy_vector(n) != 0 for n in names])  # (F, dof)
    if len(masks) and masks.sum(axis=0).max() <= 1:
        q = _close_together(grid, hand_coarse, FingerSet(hand_coarse, names), T_base, q_pre, settings, use_numpy)
        return np.stack([np.where(m, q, q_pre) for m in masks])
    return np.stack([_close_together(grid, hand_coarse, FingerSet(hand_coarse, [n]), T_base, q_pre, settings,
                                     use_numpy) for n in names])


def _close_together(grid, hand, fs: FingerSet, T_base: np.ndarray, q_pre: np.ndarray, settings: SamplerSettings,
                    use_numpy: bool = False) -> np.ndarray:
    """Close the fingers of ``fs`` (disjoint joint sets) at once; (B, dof) joint values.

    Each step: a link that touches stops the joints that move it; every finger then moves by its
    largest safe step (:mod:`ngdata.closing`, bounded by the joints that still move), within
    ``[close_min_step, close_max_step]``; a joint that reaches a limit stops there.
    """
    lower, upper = hand.lower, hand.upper
    rate = fs.rate
    q = q_pre.copy()
    active = np.broadcast_to(fs.masks.any(axis=0), q.shape).copy()
    bound = None  # the lever bounds (B, n), from the first step's frames
    for _ in range(settings.close_iters):
        rows = np.flatnonzero(active.any(axis=1))
        if len(rows) == 0:
            break
        T = (T_base[rows, None] @ hand.tree.link_transforms(q[rows])).astype(np.float32)  # (b, L, 4, 4)
        if bound is None:
            bound = np.zeros((len(q), fs.n), np.float32)
            bound[rows] = fs.lever_bounds(T)
        act = active[rows]
        link_d, step = fs.step_bounds(grid, T, act, bound[rows], settings.contact_tol_m, use_numpy)
        stop = fs.stopped(link_d, settings.contact_tol_m) & act
        touched = np.flatnonzero(stop.any(axis=1))  # rows where a link touched: their steps change
        act &= ~stop
        if len(touched):
            step[touched] = fs.step_bounds(grid, T[touched], act[touched], bound[rows[touched]],
                                           settings.contact_tol_m, use_numpy)[1]
        step = np.clip(step, settings.close_min_step, settings.close_max_step)  # (b, F)
        dt = step @ fs.masks.astype(step.dtype)  # (b, dof): each joint steps with its finger
        qn = q[rows] + act * rate[None] * dt
        hit = (qn <= lower) | (qn >= upper)
        q[rows] = np.clip(qn, lower, upper)
        active[rows] = act & ~hit
    return q


def combine_fingers(hand, q_pre: np.ndarray, q_fingers: np.ndarray, T_base: np.ndarray):
    """One joint vector per candidate from per-finger closing, and the (possibly shifted) base.

    Multi-finger hands: every finger's joints are its own, so each finger's moves are summed.
    Parallel jaws (one joint, two fingers): the joint closes to the mean of the two fingers'
    travels and the base shifts along the closing axis so both fingers end where they touched.
    """
    if not hand.spec.parallel_jaw:
        return q_pre + (q_fingers - q_pre[None]).sum(axis=0), T_base
    q_sym = 0.5 * (q_fingers[0] + q_fingers[1])
    link = hand.tree.link_index[hand.spec.fingers[0].links[0]]
    p_own = (T_base[:, None] @ hand.tree.link_transforms(q_fingers[0]))[:, link, :3, 3]
    p_sym = (T_base[:, None] @ hand.tree.link_transforms(q_sym))[:, link, :3, 3]
    shifted = T_base.copy()
    shifted[:, :3, 3] += p_own - p_sym
    return q_sym, shifted


def _spread_out(points: np.ndarray, depth: np.ndarray, spacing: float, k: int) -> list[int]:
    """Indices of up to ``k`` points, deepest first, each ``spacing`` from those already taken
    (greedy: the next taken is the deepest still ``spacing`` from all taken)."""
    order = np.argsort(depth)
    pts = np.asarray(points)[order]
    free = np.ones(len(order), bool)
    taken: list[int] = []
    while len(taken) < k:
        left = np.flatnonzero(free)
        if not len(left):
            break
        i = left[0]
        taken.append(int(order[i]))
        free &= np.linalg.norm(pts - pts[i], axis=1) >= spacing
        free[i] = False
    return taken


def evaluate(obj, hand_fine, T_base: np.ndarray, q: np.ndarray, settings: SamplerSettings, grid=None):
    """Exact final check of closed grasps. Returns (status reason or None, Grasp fields) per row."""
    posed = hand_fine.pose(T_base, q)
    B, N, _ = posed.points.shape
    flat = posed.points.reshape(-1, 3)
    # exact queries only where the grid says the hand is near the object (the grid errs by less
    # than a spacing); elsewhere the grid's lower bound stands and no contact can form
    sdf = grid(flat) if grid is not None else np.full(len(flat), -np.inf)
    spacing = getattr(grid, "spacing", settings.grid_spacing_m)  # a grid on a large object may be coarser
    near_all = np.flatnonzero(sdf < settings.contact_dist_m + 2 * spacing)
    closest = np.zeros((len(flat), 3))
    face = np.full(len(flat), -1)
    sdf[near_all], closest[near_all], face[near_all] = obj.sdf.query(flat[near_all])
    sdf, closest, face = sdf.reshape(B, N), closest.reshape(B, N, 3), face.reshape(B, N)
    palm_links = {hand_fine.tree.link_index[n] for n in hand_fine.palm_links}
    rho = obj.max_radius_m
    results = []
    for b in range(B):
        if sdf[b].min() < -settings.penetration_tol_m:
            results.append(("penetration", None))
            continue
        near = np.flatnonzero(sdf[b] < settings.contact_dist_m)
        links = posed.link_ids[near]
        pts, nrm, lks = [], [], []
        for lk in np.unique(links):
            cand = near[links == lk]
            for k in _spread_out(closest[b, cand], sdf[b, cand], settings.contact_spacing_m,
                                 settings.max_contacts_per_link):
                k = cand[k]
                gap = posed.points[b, k] - closest[b, k]
                dist = np.linalg.norm(gap)
                # contact normal: hand-to-object direction (exact at edges), else the face normal
                n_out = gap / dist if dist > 1e-4 and sdf[b, k] > 0 else obj.mesh.face_normals[face[b, k]]
                pts.append(closest[b, k])
                nrm.append(-n_out)
                lks.append(lk)
        n_links = len(set(lks))
        if n_links < settings.min_contacts:
            results.append(("too_few_contacts", None))
            continue
        if all(lk in palm_links for lk in lks):
            results.append(("palm_only", None))
            continue
        pts, nrm = np.array(pts), np.array(nrm)
        if not force_closure(pts, nrm, rho=rho, mu=settings.friction, edges=settings.cone_edges,
                             soft=settings.soft_contacts, torsion_m=settings.torsion_m):
            results.append(("not_force_closure", None))
            continue
        results.append((None, dict(contact_points=pts, contact_normals=nrm, contact_links=np.array(lks),
                                   epsilon_l1=None, volume_l1=None, min_sdf_m=float(sdf[b].min()))))
    return results


def fill_quality(grasps: list[Grasp], rho: float, settings: SamplerSettings, linf: bool = False) -> None:
    """Compute the epsilon and volume (and with ``linf`` the L-infinity epsilon) of the grasps that
    lack them, in place. ``rho`` is the object's maximum radius (metres), the torque scale."""
    for g in grasps:
        if g.epsilon_l1 is not None and (not linf or g.epsilon_linf is not None):
            continue
        qual = grasp_quality(g.contact_points, g.contact_normals, rho=rho, mu=settings.friction,
                             edges=settings.cone_edges, soft=settings.soft_contacts, torsion_m=settings.torsion_m,
                             linf=linf)
        if qual.epsilon_l1 == 0.0:  # the linear program and Qhull disagree at the numerical margin
            log.warning("grasp from candidate %d: force closure by the linear program, epsilon 0 by the hull",
                        g.candidate)
        g.epsilon_l1, g.volume_l1 = qual.epsilon_l1, qual.volume_l1
        if linf:
            g.epsilon_linf = qual.epsilon_linf


def fill_top_quality(grasps: list[Grasp], k: int, rho: float, settings: SamplerSettings) -> np.ndarray:
    """Epsilon where it decides a top-``k`` ranking, and a bound where it cannot: (N,) values, the
    exact ``epsilon_l1`` of at least the ``k`` best grasps and of every grasp that could be among
    them, and for the others their :func:`ngdata.quality.epsilon_upper_bound`, below the k-th best
    exact value. So the top k, their order and any quantile above the k-th value are those of the
    exact epsilons, with hulls only for the grasps that could matter (in place: fills
    ``epsilon_l1`` / ``volume_l1`` and ``epsilon_ub``)."""
    for g in grasps:
        if g.epsilon_l1 is None and g.epsilon_ub is None:
            g.epsilon_ub = (1 + 1e-6) * epsilon_upper_bound(  # a margin for the hull's own rounding
                g.contact_points, g.contact_normals, rho=rho, mu=settings.friction, edges=settings.cone_edges,
                soft=settings.soft_contacts, torsion_m=settings.torsion_m)
    k = min(k, len(grasps))
    top: list[float] = []  # the k best exact epsilons so far, a min-heap: top[0] is the k-th
    for g in grasps:
        if g.epsilon_l1 is not None:
            _keep_best(top, g.epsilon_l1, k)
    # the most promising first; once a bound is below the k-th best, so are all after it
    for g in sorted((g for g in grasps if g.epsilon_l1 is None), key=lambda g: -g.epsilon_ub):
        if k == 0 or (len(top) == k and g.epsilon_ub < top[0]):
            break
        fill_quality([g], rho, settings)
        _keep_best(top, g.epsilon_l1, k)
    return np.array([g.epsilon_l1 if g.epsilon_l1 is not None else g.epsilon_ub for g in grasps], float)


def _keep_best(heap: list[float], value: float, k: int) -> None:
    """Push ``value`` into the min-heap of the ``k`` largest values."""
    if len(heap) < k:
        heapq.heappush(heap, value)
    elif value > heap[0]:
        heapq.heapreplace(heap, value)


def exact_check_hand(hand_name: str, settings: SamplerSettings):
    """The hand as :func:`evaluate` samples it (``eval_points`` surface points, its own seed)."""
    from ngdata.hands import load_hand

    return load_hand(hand_name, surface_points=settings.eval_points, seed=1, hull_vertices=True)


def object_grid(obj, settings: SamplerSettings):
    """The object's signed-distance grid at ``grid_spacing_m`` (cached on disk)."""
    from ngdata.sdfgrid import SDFGrid

    return SDFGrid(obj.mesh.vertices, obj.mesh.faces, spacing=settings.grid_spacing_m, cache=True)


def repose(obj, hand_fine, grasp: Grasp, T_base: np.ndarray, q: np.ndarray, settings: SamplerSettings,
           grid=None) -> tuple[str | None, Grasp | None]:
    """``grasp`` moved to ``(T_base (4, 4) in the object frame, q (dof,))``, where a physics settle
    left it: (None, the new grasp with its contacts and epsilon) if it passes :func:`evaluate`'s
    checks, else (the rejection reason, None). It keeps the grasp's candidate and approach class."""
    [(reason, fields)] = evaluate(obj, hand_fine, np.asarray(T_base, float)[None], np.asarray(q, float)[None],
                                  settings, grid)
    if reason is not None:
        return reason, None
    moved = Grasp(T_base=np.asarray(T_base, float), T_palm=T_base @ hand_fine.T_base_palm, q=np.asarray(q, float),
                  candidate=grasp.candidate, approach_class=grasp.approach_class, **fields)
    fill_quality([moved], obj.max_radius_m, settings)
    return None, moved


def sample_grasps(obj, hand_name: str, n_wanted: int, rng: np.random.Generator, settings: SamplerSettings,
                  grid=None, progress=None, enough=None) -> SampleResult:
    """Sample candidates in batches until ``accept_factor x n_wanted`` are accepted (and, if given,
    ``enough(grasps)`` is true) or the candidate budget is spent. ``progress`` is an optional
    callable(candidates, accepted)."""
    from ngdata.hands import load_hand

    coarse = load_hand(hand_name, surface_points=settings.approach_points, hull_vertices=True)
    fine = exact_check_hand(hand_name, settings)
    if grid is None:
        grid = object_grid(obj, settings)
    target = int(np.ceil(settings.accept_factor * n_wanted))
    result = SampleResult([], 0)
    proposal = ApproachProposal(obj.mesh.principal_inertia_vectors, hand_adapt_floor(settings, hand_name),
                                settings.adapt_oversample, settings.adapt_prior)
    seat_limit = settings.seat_max_m.get(hand_name) if settings.adapt_reward == "seated" else None
    while result.candidates < settings.max_candidates and (
            result.accepted < target or (enough is not None and not enough(result.grasps))):
        B = min(settings.batch, settings.max_candidates - result.candidates)
        if seat_limit is not None:  # the seat tests (run by ``enough``) so far, per class
            proposal.seated = np.bincount([g.approach_class for g in result.grasps
                                           if g.seat_m is not None and g.seat_m < seat_limit],
                                          minlength=APPROACH_CLASSES)
        R, aim, q_pre, cls = proposal.draw(obj, coarse, B, rng, settings)
        good = np.zeros(B, bool)
        c, status = approach(grid, coarse, R, aim, q_pre, obj.max_radius_m, settings, rng)
        result.rejected["collision_at_start"] += int((status == 1).sum())
        result.rejected["no_contact_on_approach"] += int((status == 2).sum())
        ok = np.flatnonzero(status == 0)
        if len(ok):
            T_base = _palm_to_base(coarse, R[ok], c[ok])
            q_f = auto_grasp(grid, coarse, T_base, q_pre[ok], settings)
            q, T_base = combine_fingers(coarse, q_pre[ok], q_f, T_base)
            for i, (reason, fields) in enumerate(evaluate(obj, fine, T_base, q, settings, grid)):
                if reason is not None:
                    result.rejected[reason] += 1
                    continue
                T_palm = T_base[i] @ coarse.T_base_palm
                good[ok[i]] = True
                result.grasps.append(Grasp(T_base=T_base[i], T_palm=T_palm, q=q[i],
                                           candidate=result.candidates + int(ok[i]),
                                           approach_class=int(cls[ok[i]]), **fields))
        proposal.update(cls, good)
        result.candidates += B
        if progress is not None:
            progress(B, result.accepted)
    result.approach_tried, result.approach_accepted = proposal.tried.copy(), proposal.accepted.copy()
    return result
