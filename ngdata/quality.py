"""Grasp quality: the grasp wrench space (GWS), Ferrari-Canny epsilon and GWS volume.

Each contact ``i`` (point ``p_i`` on the object, unit normal ``n_i`` pointing *into* the object, the
direction the finger pushes) contributes the edges of its linearised Coulomb friction cone,
``f_ik = n_i + mu (cos a_k t1 + sin a_k t2)`` for ``k = 1..m``, each with unit normal component.
Its wrenches are ``w = (f, (p - c) x f / rho)`` with ``c`` the object's centre (the canonical
origin) and ``rho`` the object's maximum radius, so forces and torques are commensurate. A *soft*
contact (the default, GraspIt's soft-finger model) also resists torsion about its normal up to
``torsion_m`` x the normal force: two more primitives per contact, the unit normal force with
``+- torsion_m n / rho`` of torque (a linearised soft-finger wrench set).

- L1 GWS: convex hull of every contact's wrenches (sum of normal forces <= 1).
- L-infinity GWS: Minkowski sum of the contacts' wrench sets, each with the zero wrench included
  (every contact's normal force in [0, 1]). Its hull is never built (it has up to E^C vertices);
  its epsilon is the minimum over unit directions u of its support function
  ``h(u) = sum_i max(0, max_k u . w_ik)``, minimised from the L1 hull's facet normals and random
  directions with a local search: an upper bound that is tight when the search finds the minimum.
- epsilon: radius of the largest origin-centred ball inside the GWS (0 if the origin is not
  strictly inside, including degenerate, lower-dimensional hulls); force closure = epsilon > 0.
- volume: the 6-D volume of the L1 hull.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

log = logging.getLogger(__name__)

DEFAULT_FRICTION = 0.8  # rubber finger pads on cardboard/plastic (GraspIt's tables: 0.3-1.0)
DEFAULT_CONE_EDGES = 8
DEFAULT_TORSION_M = 0.005  # soft-contact patch radius, metres


@dataclass(frozen=True)
class Quality:
    epsilon_l1: float
    volume_l1: float
    epsilon_linf: float | None = None

    @property
    def force_closure(self) -> bool:
        return self.epsilon_l1 > 0.0


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of (..., 3) arrays (broadcast), the same values at half its cost on the
    sampler's small arrays (it checks and moves axes first)."""
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (C, 3) orthogonal to unit normals ``n`` (C, 3)."""
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = cross3(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, cross3(n, t1)


def contact_wrenches(points: np.ndarray, normals_in: np.ndarray, centre: np.ndarray, rho: float,
                     mu: float = DEFAULT_FRICTION, edges: int = DEFAULT_CONE_EDGES,
                     soft: bool = True, torsion_m: float = DEFAULT_TORSION_M) -> np.ndarray:
    """Primitive wrenches (C, E, 6) of C contacts; E = edges (point) or 2 x edges (soft)."""
    p = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals_in, float).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = tangent_basis(n)
    a = 2 * np.pi * np.arange(edges) / edges
    f = n[:, None] + mu * (np.cos(a)[None, :, None] * t1[:, None] + np.sin(a)[None, :, None] * t2[:, None])
    tau = cross3((p - centre)[:, None], f) / rho
    w = np.concatenate([f, tau], axis=-1)  # (C, edges, 6)
    if soft:
        torque_n = cross3(p - centre, n) / rho
        twist = torsion_m * n / rho
        extra = np.stack([np.concatenate([n, torque_n + twist], -1), np.concatenate([n, torque_n - twist], -1)], 1)
        w = np.concatenate([w, extra], axis=1)
    return w


#: Fixed unit directions (seeded) tried before the linear program of :func:`contains_origin`.
_WITNESS_DIRECTIONS = np.random.default_rng(20221214).normal(size=(256, 6))
_WITNESS_DIRECTIONS /= np.linalg.norm(_WITNESS_DIRECTIONS, axis=1, keepdims=True)


def _separating_direction(W: np.ndarray, iters: int = 20) -> np.ndarray | None:
    """A direction d with W d <= 0 for every row of (K, 6) ``W``, searched for ``iters`` steps from
    minus the rows' mean (the first look: do all rows lie on the mean's side?), each step moving d
    away from the unit rows it still has on its positive side; None if none was found (which
    proves nothing), and at once for rows that average to zero (no start direction)."""
    d = -W.mean(axis=0)
    if not np.linalg.norm(d) > 0:
        return None
    unit = W / np.maximum(np.linalg.norm(W, axis=1, keepdims=True), 1e-300)
    for _ in range(iters):
        ahead = W @ d > 0
        if not ahead.any():
            return d
        d = d - 0.1 * np.linalg.norm(d) * unit[ahead].mean(axis=0)
    return None


def closure_program(W: np.ndarray) -> dict:
    """The linear program of :func:`contains_origin` for (K, 6) wrenches ``W``, as keyword
    arguments of :func:`ngdata.lp.solve_lp`: maximise t over convex weights lambda_i = t + mu_i
    (mu_i >= 0, 0 <= t <= 1) that combine the wrenches to zero: W^T (t 1 + mu) = 0,
    K t + sum mu = 1. The origin is strictly inside iff the optimum has t > 0; outside, the
    program is infeasible. (Seven equality rows; with lambda_i >= t as K more rows it took twice
    as long.)"""
    K = len(W)
    c = np.zeros(K + 1)
    c[-1] = -1.0
    A_eq = np.zeros((W.shape[1] + 1, K + 1))
    A_eq[:-1, :K], A_eq[:-1, K] = W.T, W.sum(axis=0)
    A_eq[-1, :K], A_eq[-1, K] = 1.0, K
    b_eq = np.zeros(W.shape[1] + 1)
    b_eq[-1] = 1.0
    upper = np.full(K + 1, np.inf)
    upper[-1] = 1.0
    return {"c": c, "A_eq": A_eq, "b_eq": b_eq, "lower": 0.0, "upper": upper}


def contains_origin(wrenches: np.ndarray) -> bool:
    """Whether the origin lies strictly inside the convex hull of (K, 6) wrenches (a linear
    program: full rank, and a convex combination summing to zero with every weight > 0).

    Before the program, cheap witnesses: if every wrench lies in a closed half-space through the
    origin (tried: 256 fixed directions, the wrenches' mean, and 20 steps of a search for a
    separating direction), the origin is not strictly inside. On human-hand candidates these
    settle over 80 % of the grasps that are not force closure, at a tenth of the program's cost."""
    from ngdata.lp import solve_lp

    W = np.asarray(wrenches, float)
    if len(W) < 7 or np.linalg.matrix_rank(W, tol=1e-9) < W.shape[1]:
        return False
    if (W @ _WITNESS_DIRECTIONS.T).max(axis=0).min() <= 0.0:
        return False  # a direction no wrench has a positive component along: a half-space holds them all
    if _separating_direction(W) is not None:
        return False  # likewise, a direction found by search (its first look: the wrenches' mean)
    res = solve_lp(**closure_program(W))
    return bool(res.optimal and -res.fun > 1e-9)


def _hull_epsilon_volume(points: np.ndarray, joggle: bool = False) -> tuple[float, float, ConvexHull | None]:
    """Epsilon and volume of the hull of (K, 6) points; (0, 0) if degenerate.

    ``joggle``: Qhull's joggled input (``QJ``, deterministic) for a hull known to be full-dimensional
    (the origin strictly inside): 1.45-1.75x faster than Qhull's default merging on the human hand's
    6,600-facet hulls, with epsilon and volume within 2e-9 of it, relative (``bench/sampler.py
    --hull``). Not for degenerate input: joggling would give a flat hull a tiny volume instead of none.
    """
    if len(points) < 7:
        return 0.0, 0.0, None
    try:
        hull = ConvexHull(points, qhull_options="QJ") if joggle else ConvexHull(points)
    except QhullError:  # lower-dimensional (e.g. coplanar wrenches): no 6-D interior
        return 0.0, 0.0, None
    offsets = hull.equations[:, -1]  # normal . x + offset <= 0 inside, normals unit length
    eps = float(max(0.0, -offsets.max()))
    return eps, float(hull.volume), hull


def linf_epsilon(wrenches: np.ndarray, seed_directions: np.ndarray | None = None, n_random: int = 4000,
                 seed: int = 0, starts: int = 12, trials: int = 16, iters: int = 300) -> float:
    """Epsilon of the L-infinity GWS: min over unit u of sum_i max(0, max_k u . w_ik).

    wrenches : (C, E, 6) per-contact primitive wrenches

    The support function is evaluated at ``n_random`` random unit directions and the
    ``seed_directions`` (the L1 hull's facet normals); from the ``starts`` best, a batched
    adaptive random search on the sphere (``trials`` perturbations per start and iteration, the
    step grown x1.5 after a gain and shrunk x0.7 otherwise) descends for up to ``iters``
    iterations. The result is the smallest support value seen: an upper bound of the true
    epsilon, never below it. On 60 human-hand grasps it matched or beat a five-start Nelder-Mead
    search on every grasp but one (0.14 % above), in under half its time.
    """
    W = np.asarray(wrenches, float)
    C, E, _ = W.shape
    flat = W.reshape(C * E, 6)

    def support(U: np.ndarray) -> np.ndarray:  # (M, 6) -> (M,)
        return np.maximum((U @ flat.T).reshape(len(U), C, E).max(axis=2), 0.0).sum(axis=1)

    rng = np.random.default_rng(seed)
    U = rng.normal(size=(n_random, 6))
    if seed_directions is not None:
        U = np.concatenate([U, seed_directions])
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    h = support(U)
    first = np.argsort(h)[:starts]
    x, hx = U[first].copy(), h[first].copy()
    step = np.full(len(x), 0.1)
    rows = np.arange(len(x))
    for _ in range(iters):
        trial = x[:, None] + step[:, None, None] * rng.normal(size=(len(x), trials, 6))
        trial /= np.linalg.norm(trial, axis=2, keepdims=True)
        ht = support(trial.reshape(-1, 6)).reshape(len(x), trials)
        j = ht.argmin(axis=1)
        gain = ht[rows, j] < hx
        x[gain], hx[gain] = trial[rows[gain], j[gain]], ht[rows[gain], j[gain]]
        step = np.where(gain, 1.5 * step, 0.7 * step)
        if step.max() < 1e-7:
            break
    return max(float(hx.min()), 0.0)


def minkowski_vertices(sets: list[np.ndarray], max_points: int = 20000) -> np.ndarray:
    """Hull vertices of the Minkowski sum of point sets (each (K_i, 6)), reduced after each sum."""
    acc = np.zeros((1, sets[0].shape[1]))
    for s in sets:
        acc = (acc[:, None, :] + s[None, :, :]).reshape(-1, acc.shape[1])
        if len(acc) > 64:
            try:
                acc = acc[ConvexHull(acc).vertices]
            except QhullError:
                pass
        if len(acc) > max_points:
            raise ValueError(f"Minkowski sum grew past {max_points} hull vertices")
    return acc


def force_closure(points: np.ndarray, normals_in: np.ndarray, centre=(0.0, 0.0, 0.0), rho: float = 0.1,
                  mu: float = DEFAULT_FRICTION, edges: int = DEFAULT_CONE_EDGES, soft: bool = True,
                  torsion_m: float = DEFAULT_TORSION_M) -> bool:
    """The force-closure verdict of :func:`grasp_quality` (epsilon > 0) without building the hull:
    the origin strictly inside the L1 grasp wrench space (:func:`contains_origin`)."""
    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) == 0:
        return False
    w = contact_wrenches(points, normals_in, np.asarray(centre, float), rho, mu, edges, soft, torsion_m)
    return contains_origin(w.reshape(-1, 6))


def epsilon_upper_bound(points: np.ndarray, normals_in: np.ndarray, centre=(0.0, 0.0, 0.0), rho: float = 0.1,
                        mu: float = DEFAULT_FRICTION, edges: int = DEFAULT_CONE_EDGES, soft: bool = True,
                        torsion_m: float = DEFAULT_TORSION_M, rounds: int = 4) -> float:
    """An upper bound of :func:`grasp_quality`'s L1 epsilon without the hull (about 1/20 of its cost
    on the human hand's grasps; arguments as there).

    Epsilon is the smallest support value ``h(u) = max_i u . w_i`` over unit directions u, so any
    unit u bounds it from above. The best of 256 fixed directions starts a search: a ray from the
    origin along u leaves the wrench space through some facet, whose unit normal n is found by a
    linear program (minimise ``max_i u' . w_i`` over ``u . u' = 1``; ``u'`` is the facet's normal
    scaled), and ``h(n)``, that facet's distance, is the next bound; then the ray along n, for
    ``rounds`` rounds or until it stops improving. Each bound is evaluated as ``h`` of a unit
    vector in float64, so it is never below the true epsilon (rounding aside); on stored human
    grasps it is within a few per cent of it.
    """
    from ngdata.lp import solve_lp

    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) == 0:
        return 0.0
    W = contact_wrenches(points, normals_in, np.asarray(centre, float), rho, mu, edges, soft, torsion_m).reshape(-1, 6)
    h = (_WITNESS_DIRECTIONS @ W.T).max(axis=1)
    best = float(h.min())
    if best <= 0:
        return 0.0  # a half-space holds every wrench: not force closure
    u = _WITNESS_DIRECTIONS[int(np.argmin(h))]
    K = len(W)
    A_ub = np.hstack([W, -np.ones((K, 1))])  # W u' - t <= 0
    c = np.zeros(7)
    c[-1] = 1.0
    for _ in range(rounds):
        res = solve_lp(c, A_eq=np.append(u, 0.0)[None], b_eq=[1.0], A_ub=A_ub, b_ub=np.zeros(K), lower=-np.inf)
        if not res.optimal:
            break
        n = res.x[:6] / np.linalg.norm(res.x[:6])
        value = float((W @ n).max())
        if not value < best:
            break
        best, u = value, n
    return max(best, 0.0)  # a negative support value: the origin is outside, epsilon 0


def grasp_quality(points: np.ndarray, normals_in: np.ndarray, centre=(0.0, 0.0, 0.0), rho: float = 0.1,
                  mu: float = DEFAULT_FRICTION, edges: int = DEFAULT_CONE_EDGES, soft: bool = True,
                  torsion_m: float = DEFAULT_TORSION_M, linf: bool = False,
                  volume_always: bool = False) -> Quality:
    """Ferrari-Canny epsilon and GWS volume of a grasp's contacts (object frame, metres).

    Parameters
    ----------
    points : (C, 3) contact points on the object
    normals_in : (C, 3) contact normals pointing into the object
    centre : torque origin (the object's centre of mass)
    rho : torque scale, the object's maximum radius (metres)
    linf : also compute the L-infinity epsilon and volume (slower for many contacts)
    volume_always : compute the hull volume also when the grasp is not force closure
    """
    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) == 0:
        return Quality(0.0, 0.0, 0.0 if linf else None)
    w = contact_wrenches(points, normals_in, np.asarray(centre, float), rho, mu, edges, soft, torsion_m)
    if not contains_origin(w.reshape(-1, 6)):  # cheap test first: no hull for non-closure grasps
        return Quality(0.0, _hull_epsilon_volume(w.reshape(-1, 6))[1] if volume_always else 0.0,
                       0.0 if linf else None)
    eps1, vol1, hull = _hull_epsilon_volume(w.reshape(-1, 6), joggle=True)
    eps_inf = None
    if linf:
        eps_inf = linf_epsilon(w, hull.equations[:, :-1] if hull is not None else None)
    return Quality(eps1, vol1, eps_inf)


#: Gravity directions of the physics check (object frame): +-x, +-y, +-z.
GRAVITY_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def squeeze_balanced(points: np.ndarray, normals_in: np.ndarray, pushing: np.ndarray, groups: np.ndarray,
                     com: np.ndarray, weight_n: float, force_n: float, mu: float = DEFAULT_FRICTION,
                     edges: int = DEFAULT_CONE_EDGES, soft: bool = True, torsion_m: float = DEFAULT_TORSION_M,
                     min_fraction: float = 0.5, directions: np.ndarray = GRAVITY_DIRECTIONS) -> bool:
    """Whether a squeezing grasp can hold the object still against its weight, statically.

    Force closure says *some* contact forces resist any wrench; a squeezing hand does not choose
    its forces freely: its motors push every touching finger link. Here every pushing group (a
    finger link: ``groups`` (C,) ids where ``pushing`` (C,) is True) presses with a total normal
    force between ``min_fraction x force_n`` and ``force_n`` newtons, shared among its contacts,
    and non-pushing contacts (the palm, fixed in space) react with any normal force >= 0. The
    grasp is *balanced* when, for every gravity direction in ``directions`` (the six of the
    physics check), friction-cone forces with such normal forces cancel the weight ``weight_n``
    (newtons, at ``com``, metres) in force and torque: one small LP per direction. Fingers that
    all push one way, or a thumb too weak to oppose them, fail it even when the contacts are in
    force closure. ``points`` (C, 3) metres, ``normals_in`` (C, 3) unit, into the object.
    """
    from ngdata.lp import solve_lp

    if len(np.asarray(points).reshape(-1, 3)) == 0:
        return False
    return all(solve_lp(**prog).optimal for prog in squeeze_programs(
        points, normals_in, pushing, groups, com, weight_n, force_n, mu, edges, soft, torsion_m, min_fraction,
        directions))


def squeeze_programs(points, normals_in, pushing, groups, com, weight_n, force_n, mu=DEFAULT_FRICTION,
                     edges=DEFAULT_CONE_EDGES, soft=True, torsion_m=DEFAULT_TORSION_M, min_fraction=0.5,
                     directions=GRAVITY_DIRECTIONS):
    """The feasibility programs of :func:`squeeze_balanced` (same arguments, at least one contact),
    one per gravity direction, lazily, as keyword arguments of :func:`ngdata.lp.solve_lp`."""
    p = np.asarray(points, float).reshape(-1, 3)
    w = contact_wrenches(p, normals_in, np.asarray(com, float), 1.0, mu, edges, soft, torsion_m)  # (C, E, 6)
    C, E, _ = w.shape
    A = w.reshape(C * E, 6).T  # every primitive has a unit normal component
    pushing, groups = np.asarray(pushing, bool), np.asarray(groups)
    rows = []
    for gid in np.unique(groups[pushing]):
        row = np.zeros(C * E)
        row[np.repeat(pushing & (groups == gid), E)] = 1.0
        rows.append(row)
    # min_fraction F <= group normal force <= F, as two rows of A_ub x <= b_ub
    A_ub = np.vstack([*rows, *(-r for r in rows)]) if rows else None
    b_ub = np.concatenate([np.full(len(rows), force_n), np.full(len(rows), -min_fraction * force_n)]) if rows else None
    for d in np.asarray(directions, float):
        b_eq = np.concatenate([-weight_n * d, np.zeros(3)])  # contact wrench + weight = 0
        yield {"c": np.zeros(C * E), "A_eq": A, "b_eq": b_eq, "A_ub": A_ub, "b_ub": b_ub}
