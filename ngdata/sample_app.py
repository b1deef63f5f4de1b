"""``ngdata sample``: sample, select and physics-check the grasps of one (object, hand) pair.

Writes into ``out``:

- ``grasps.zarr``: the selected grasps (schema below; the dataset store holds the same arrays);
- ``summary.json``: candidates, accepted, selected, epsilon quartiles, sim success, timings,
  rejection reasons, settings;
- ``sheet.png``: a contact sheet of the selected grasps (object + posed hand).

``grasps.zarr`` arrays (K selected grasps, C = most contacts of any grasp, object frame, metres):

=====================  =================  =======  ==========================================
array                  shape              dtype    meaning
=====================  =================  =======  ==========================================
T_base                 (K, 4, 4)          float64  hand base frame in the object frame
T_palm                 (K, 4, 4)          float64  palm frame (+z approach) in the object frame
q                      (K, dof)           float64  joint values (rad / m), attrs ``joint_names``
contact_points         (K, C, 3)          float32  contacts on the object surface (NaN padded)
contact_normals        (K, C, 3)          float32  unit, into the object (NaN padded)
contact_links          (K, C)             int16    hand tree link index (-1 padded)
n_contacts             (K,)               int16
epsilon_l1             (K,)               float64  Ferrari-Canny epsilon, L1 GWS
volume_l1              (K,)               float64  GWS volume, L1
epsilon_linf           (K,)               float64  Ferrari-Canny epsilon, L-infinity GWS
sim_success            (K,)               bool     physics check verdict
sim_displacement_m     (K, 6)             float32  per gravity direction (NaN: not run, dropped before)
sim_settle_m           (K,)               float32  displacement while the grip settled
squeeze_balanced       (K,)               bool     the static squeeze test (quality.squeeze_balanced)
candidate              (K,)               int64    candidate index (reproducible with the seed)
=====================  =================  =======  ==========================================
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ngdata.errors import NgDataError

log = logging.getLogger(__name__)

GRASPS_SCHEMA = "ngdata.grasps"
GRASPS_VERSION = "0.1.0"


def _quartiles(x) -> dict:
    if len(x) == 0:
        return {"q25": None, "median": None, "q75": None}
    q25, q50, q75 = np.percentile(np.asarray(x, float), [25, 50, 75])
    return {"q25": float(q25), "median": float(q50), "q75": float(q75)}


def write_grasps(path: Path, grasps, hand, attrs: dict) -> None:
    """Write selected grasps as a Zarr v3 group (arrays by role, units in attributes)."""
    import zarr

    K = len(grasps)
    C = max((len(g.contact_links) for g in grasps), default=0)
    cp = np.full((K, C, 3), np.nan, np.float32)
    cn = np.full((K, C, 3), np.nan, np.float32)
    cl = np.full((K, C), -1, np.int16)
    for k, g in enumerate(grasps):
        c = len(g.contact_links)
        cp[k, :c], cn[k, :c], cl[k, :c] = g.contact_points, g.contact_normals, g.contact_links
    root = zarr.open_group(str(path), mode="w", zarr_format=3)
    root.attrs.update({"schema": GRASPS_SCHEMA, "schema_version": GRASPS_VERSION, **attrs})

    def put(name, data, unit, meaning, **extra):
        arr = root.create_array(name, data=np.asarray(data))
        arr.attrs.update({"unit": unit, "frame": "object", "meaning": meaning, **extra})

    put("T_base", np.array([g.T_base for g in grasps]).reshape(K, 4, 4), "m", "hand base frame pose")
    put("T_palm", np.array([g.T_palm for g in grasps]).reshape(K, 4, 4), "m", "palm frame pose (+z approach)")
    put("q", np.array([g.q for g in grasps]).reshape(K, hand.dof), "rad|m", "joint values",
        joint_names=hand.joint_names)
    put("contact_points", cp, "m", "contact points on the object surface, NaN padded")
    put("contact_normals", cn, "1", "contact normals into the object, NaN padded")
    put("contact_links", cl, "1", "hand link index of each contact, -1 padded", link_names=hand.tree.link_names)
    put("n_contacts", np.array([len(g.contact_links) for g in grasps], np.int16), "1", "contacts per grasp")
    for name in ("epsilon_l1", "volume_l1", "epsilon_linf"):
        put(name, np.array([np.nan if getattr(g, name) is None else getattr(g, name) for g in grasps], float),
            "1", f"grasp wrench space {name.replace('_', ' ')}")
    put("sim_success", np.array([bool(g.sim_success) for g in grasps]), "1", "physics verdict")
    put("sim_displacement_m", np.array([np.full(6, np.nan) if g.sim_displacement_m is None else g.sim_displacement_m
                                        for g in grasps], np.float32).reshape(K, 6), "m",
        "object displacement under gravity along +x, -x, +y, -y, +z, -z")
    put("sim_settle_m", np.array([np.nan if g.sim_settle_m is None else g.sim_settle_m for g in grasps], np.float32),
        "m", "object displacement while the grip settled")
    put("squeeze_balanced", np.array([bool(g.squeeze_balanced) for g in grasps]), "1",
        "fixed squeeze forces with friction hold the object statically (quality.squeeze_balanced)")
    put("candidate", np.array([g.candidate for g in grasps], np.int64), "1", "candidate index")


#: The arrays every reader of a grasps group needs, and the attributes that name its object and hand.
REQUIRED_GRASP_ARRAYS = ("T_base", "T_palm", "q", "epsilon_l1", "sim_success")
REQUIRED_GRASP_ATTRS = ("object", "object_source", "hand")


def read_grasps(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of a ``grasps.zarr`` group, plus ``attrs``. A folder that is not a grasps group, a missing
    or damaged array (:data:`REQUIRED_GRASP_ARRAYS`) or attribute, or arrays that disagree on the number of
    grasps: one :class:`NgDataError` naming the folder and the array."""
    import zarr

    path = Path(path)
    if not path.is_dir():
        raise NgDataError(f"{path}: no grasps group there (a `ngdata sample` output folder holds grasps.zarr)")
    try:
        root = zarr.open_group(str(path), mode="r")
        attrs = dict(root.attrs)
    except Exception as exc:  # noqa: BLE001  (zarr raises many types for a folder that is not a group)
        raise NgDataError(f"{path}: not a grasps group: zarr cannot open it ({type(exc).__name__}: {exc})") from None
    if attrs.get("schema") != GRASPS_SCHEMA:
        raise NgDataError(f"{path}: not a grasps group (schema {attrs.get('schema')!r})")
    missing = [k for k in REQUIRED_GRASP_ATTRS if k not in attrs]
    if missing:
        raise NgDataError(f"{path}: damaged grasps group: missing attribute {', '.join(map(repr, missing))}")
    try:
        names = sorted(name for name, _ in root.arrays())
    except Exception as exc:  # noqa: BLE001
        raise NgDataError(f"{path}: damaged grasps group: its arrays cannot be listed ({type(exc).__name__}: "
                          f"{exc})") from None
    missing = [k for k in REQUIRED_GRASP_ARRAYS if k not in names]
    if missing:
        raise NgDataError(f"{path}: damaged grasps group: missing array {', '.join(map(repr, missing))} "
                          f"(it has {', '.join(names) or 'no arrays'})")
    out = {}
    for name in names:
        try:
            out[name] = root[name][...]
        except Exception as exc:  # noqa: BLE001  (a truncated or corrupt chunk: zarr's codecs raise many types)
            raise NgDataError(f"{path}: array {name!r} is damaged: it cannot be read ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:160]})") from None
    K = len(out["T_base"])
    for name in REQUIRED_GRASP_ARRAYS:
        a = out[name]
        if a.ndim == 0 or len(a) != K:
            raise NgDataError(f"{path}: array {name!r} has shape {a.shape}, but T_base holds {K} grasps")
    if out["T_base"].shape[1:] != (4, 4):
        raise NgDataError(f"{path}: array 'T_base' has shape {out['T_base'].shape}, expected (K, 4, 4)")
    out["attrs"] = attrs
    return out


def hand_quality_share(settings, hand_name: str) -> float:
    """The hand's ``sampler.quality_share`` (1: no quality preference); a clear error if out of (0, 1]."""
    for name, share in settings.quality_share.items():
        if not (np.isfinite(share) and 0 < share <= 1):
            raise NgDataError(f"sampler.quality_share.{name}={share}: must be in (0, 1] (1: no preference)")
    return float(settings.quality_share.get(hand_name, 1.0))


def selection_tiers(balanced: np.ndarray, epsilon: np.ndarray, share: float) -> np.ndarray:
    """Selection tiers (N,) for :func:`ngdata.fps.farthest_point_selection`: 0 = balanced and among
    the ``ceil(share x balanced count)`` balanced grasps of highest epsilon, 1 = the other balanced
    grasps, 2 = the rest. ``balanced`` (N,) bool, ``epsilon`` (N,)."""
    balanced = np.asarray(balanced, bool)
    tiers = np.where(balanced, 1, 2)
    idx = np.flatnonzero(balanced)
    if len(idx):
        keep = int(np.ceil(share * len(idx)))
        top = idx[np.argsort(-np.asarray(epsilon, float)[idx], kind="stable")[:keep]]
        tiers[top] = 0
    return tiers


def hand_seat_limit(settings, hand_name: str) -> float | None:
    """The hand's ``sampler.seat_max_m`` (None: no seat test); a clear error if not a distance > 0."""
    for name, limit in settings.seat_max_m.items():
        if limit is not None and not (np.isfinite(limit) and limit > 0):
            raise NgDataError(f"sampler.seat_max_m.{name}={limit}: must be a distance > 0 in metres "
                              "(leave the hand out for no seat test)")
    limit = settings.seat_max_m.get(hand_name)
    return None if limit is None else float(limit)


def hand_repose_limit(settings, hand_name: str, seat_max: float | None) -> float | None:
    """The hand's ``sampler.repose_max_m`` where it has a seat test (None: no re-posing); a clear
    error if a limit is not a distance above the hand's seat limit."""
    for name, limit in settings.repose_max_m.items():
        if limit is not None and not (np.isfinite(limit) and limit > 0):
            raise NgDataError(f"sampler.repose_max_m.{name}={limit}: must be a distance > 0 in metres "
                              "(leave the hand out for no re-posing)")
    limit = settings.repose_max_m.get(hand_name)
    if limit is None or seat_max is None:
        return None
    if not (0 <= settings.repose_below_rate <= 1) or settings.repose_after < 0:
        raise NgDataError(f"sampler.repose_below_rate={settings.repose_below_rate} / sampler.repose_after="
                          f"{settings.repose_after}: the rate must be in [0, 1] and the count >= 0")
    if not (isinstance(settings.repose_rounds, int) and settings.repose_rounds >= 1):
        raise NgDataError(f"sampler.repose_rounds={settings.repose_rounds!r}: must be a whole number >= 1 "
                          "(leave the hand out of sampler.repose_max_m for no re-posing)")
    if limit <= seat_max:
        raise NgDataError(f"sampler.repose_max_m.{hand_name}={limit}: must be above the hand's seat limit "
                          f"sampler.seat_max_m.{hand_name}={seat_max} (a grasp that moves less than that "
                          "has seated)")
    return float(limit)


def reposing(tested: int, seated_as_sampled: int, after: int, below_rate: float) -> bool:
    """Whether the next seat test re-poses (``sampler.repose_below_rate``, ``repose_after``): once at
    least ``after`` grasps have been seat-tested, while fewer than ``below_rate`` of them seated as
    sampled."""
    return tested >= after and (below_rate >= 1 or seated_as_sampled < below_rate * tested)


def seat_rank_count(n: int, share: float) -> int:
    """How many of ``n`` grasps' epsilons, from the top, decide :func:`seat_candidates`' quantile
    (linear interpolation between two order statistics): all n for ``share`` 1."""
    if share >= 1:
        return n
    return n - int(np.floor((n - 1) * (1.0 - share))) if n else 0


def seat_threshold(epsilon, share: float) -> float:
    """The epsilon at which the top ``share`` of ``epsilon`` (N,) begins (-inf for share 1 or none)."""
    eps = np.asarray(epsilon, float)
    return float(np.quantile(eps, 1.0 - share)) if share < 1 and len(eps) else -np.inf


def seat_candidates(epsilon, tested, share: float) -> np.ndarray:
    """Which grasps to seat-test next, best first: indices of those not yet ``tested`` (N,) bool
    whose ``epsilon`` (N,) is within the top ``share`` of all N (at or above :func:`seat_threshold`)."""
    eps = np.asarray(epsilon, float)
    if len(eps) == 0:
        return np.zeros(0, np.int64)
    idx = np.flatnonzero(~np.asarray(tested, bool) & (eps >= seat_threshold(eps, share)))
    return idx[np.argsort(-eps[idx], kind="stable")]


def hand_seat_order(settings, hand_name: str) -> str:
    """The hand's ``sampler.seat_order`` ("epsilon" where not named); a clear error for another value."""
    order = settings.seat_order.get(hand_name, "epsilon")
    if order not in ("epsilon", "diverse"):
        raise NgDataError(f"sampler.seat_order.{hand_name}={order!r}: expected 'epsilon' or 'diverse'")
    return order


def diverse_seat_order(T_base: np.ndarray, q: np.ndarray, candidates: np.ndarray, seated: np.ndarray,
                       metric: str, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The ``candidates`` (indices into the N grasps ``T_base`` (N, 4, 4), ``q`` (N, dof)) in
    farthest-point order, continuing from the ``seated`` (N,) bool grasps: each next candidate is
    the farthest from the seated ones and the candidates before it (:func:`farthest_point_selection`)."""
    from ngdata.fps import farthest_point_selection

    tier = np.full(len(T_base), 2)  # the grasps that are neither (tested, not seated) come last, unused
    tier[candidates] = 1
    tier[np.asarray(seated, bool)] = 0
    order = farthest_point_selection(T_base, q, len(T_base), metric=metric, lower=lower, upper=upper,
                                     preferred=tier)
    return np.array([k for k in order if tier[k] == 1], np.int64)


def mark_balanced(grasps, obj, hand, settings, gravity: float) -> np.ndarray:
    """Run :func:`ngdata.quality.squeeze_balanced` on every grasp not yet tested (sets ``g.squeeze_balanced``):
    each non-palm link pushes with ``settings.squeeze_force_n``, the palm reacts, the weight is the
    object's mass (as in the physics check) at its centre of mass. Returns the flags (N,)."""
    from ngdata.physics import object_mass
    from ngdata.quality import squeeze_balanced

    palm = np.array([hand.tree.link_index[n] for n in hand.palm_links])
    com = np.asarray(obj.mesh.center_mass, float)
    weight = object_mass(obj) * gravity
    for g in grasps:
        if g.squeeze_balanced is not None:
            continue
        links = np.asarray(g.contact_links)
        g.squeeze_balanced = squeeze_balanced(g.contact_points, g.contact_normals, ~np.isin(links, palm), links, com,
                                              weight, settings.squeeze_force_n, mu=settings.friction,
                                              edges=settings.cone_edges, soft=settings.soft_contacts,
                                              torsion_m=settings.torsion_m)
    return np.array([g.squeeze_balanced for g in grasps], bool)


def run_sample(object_name: str, hand_name: str, n: int, seed: int, out: str | Path, settings, physics,
               object_unit: str | None = None, select_metric: str = "pose", sheet: bool = True,
               show_progress: bool = True) -> dict:
    """Sample -> select -> quality -> physics -> write. Returns the summary (also summary.json).

    Raises :class:`NgDataError` (after writing the summary) when no grasp is accepted.
    """
    from ngdata.fps import farthest_point_selection
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.physics import grasp_simulator
    from ngdata.sampler import (
        exact_check_hand,
        fill_quality,
        fill_top_quality,
        hand_adapt_floor,
        object_grid,
        repose,
        sample_grasps,
    )

    if n < 1:
        raise NgDataError(f"n={n}: ask for at least one grasp")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise NgDataError(f"seed={seed!r}: must be a whole number >= 0 (NumPy's generators take no negative seed)")
    settings.check()  # sampler.max_candidates=0, a share outside [0, 1], ...: before any work
    if not np.isfinite(settings.balanced_factor) or settings.balanced_factor < 0:
        raise NgDataError(f"sampler.balanced_factor={settings.balanced_factor}: must be a number >= 0 "
                          "(0: stop at the accept target)")
    share = hand_quality_share(settings, hand_name)
    seat_max = hand_seat_limit(settings, hand_name)
    seating = seat_max is not None and physics.enabled and settings.select_balanced
    repose_max = hand_repose_limit(settings, hand_name, seat_max) if seating else None
    seat_order = hand_seat_order(settings, hand_name)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    obj = load_object(object_name, unit=object_unit)
    hand = load_hand(hand_name)
    rng = np.random.default_rng(seed)
    target = int(np.ceil(settings.accept_factor * n))
    bar = tqdm(total=target, desc=f"{obj.name}/{hand.name} accepted", unit="grasp", disable=not show_progress,
               leave=False)
    seen = {"candidates": 0, "balanced": 0, "seconds_balance": 0.0, "seated": 0, "seat_tested": 0,
            "seconds_seat": 0.0, "seconds_seated_checks": 0.0, "reposed_tested": 0,
            "repose_rejected": Counter(), "seated_as_sampled": 0, "seat_tested_reposing": 0}
    want_balanced = int(np.ceil(settings.balanced_factor * n / share)) if settings.select_balanced else 0
    want_seated = int(np.ceil(settings.balanced_factor * n)) if seating else 0
    if seating:  # the stop is the seated count instead
        want_balanced = 0

    def postfix() -> None:
        post = {"candidates": f"{seen['candidates']}/{settings.max_candidates}"}
        if want_balanced:
            post["balanced"] = f"{seen['balanced']}/{want_balanced}"
        if want_seated:
            post["seated"] = f"{seen['seated']}/{want_seated}"
        bar.set_postfix(post)

    def progress(batch: int, accepted: int) -> None:
        seen["candidates"] += batch
        bar.update(min(accepted, target) - bar.n)
        postfix()

    # Every seated grasp is selected when no more than n are wanted (the selection takes the seated
    # first), so a grasp that seats goes on to the check's gravity tests from the seat test's world
    # (seating needs the physics check, so it is on whenever seat_step runs).
    check_seated = want_seated <= n

    def seat_test(T_base, q, stop_m) -> tuple[float, tuple | None]:  # (seat distance, verdict or None)
        if check_seated:
            seat_m, verdict = seat_sim.seat_and_check(T_base, q, give_up_m=seat_max, stop_m=stop_m)
            seen["seconds_seated_checks"] += seat_sim.last_gravity_s
            return seat_m, verdict
        return seat_sim.seat(T_base, q, give_up_m=stop_m), None

    def repose_step(g, seat_m: float, verdict, top: float):  # (grasp, seat distance, verdict) to keep
        """``g`` re-posed where its seat test left it and seat-tested from there (again, for up to
        ``repose_rounds`` re-posings, while that test moves it without pushing it out); ``g`` as it
        was unless one of those grasps passes the sampler's checks and seats."""
        current = g
        for round_ in range(1, settings.repose_rounds + 1):
            reason, moved = repose(obj, fine, current, *seat_sim.held_grasp(), settings, grid)
            if moved is not None and settings.repose_keep_top and moved.epsilon_l1 < top:
                reason, moved = "below_top_quality", None
            if moved is None:
                seen["repose_rejected"][reason] += 1
                break
            seen["reposed_tested"] += 1
            again = round_ < settings.repose_rounds
            seat_moved, verdict_moved = seat_test(moved.T_base, moved.q, repose_max if again else seat_max)
            if seat_moved < seat_max:
                moved.reposed_m = seat_m  # the grasp it moved into seats: it replaces the sampled one
                return moved, seat_moved, verdict_moved
            if not (again and seat_moved < repose_max):
                break
            current = moved
        return g, seat_m, verdict

    def seat_step(grasps) -> None:  # seat the best untested grasps until enough are seated
        t = time.time()
        tested = np.array([g.seat_m is not None for g in grasps], bool)
        if seat_order == "epsilon" or share < 1:
            # the epsilons that decide the top share (hulls for those only; bounds rule out the rest)
            eps = fill_top_quality(grasps, seat_rank_count(len(grasps), share), obj.max_radius_m, settings)
            top = seat_threshold(eps, share)  # repose_keep_top: a re-posed grasp must be of the quality seat-tested
            order = seat_candidates(eps, tested, share)
        else:  # every untested grasp is a candidate: no epsilon decides anything
            top, order = -np.inf, np.flatnonzero(~tested)
        if seat_order == "diverse":
            seated = np.array([g.seat_m is not None and g.seat_m < seat_max for g in grasps], bool)
            order = diverse_seat_order(np.array([g.T_base for g in grasps]), np.array([g.q for g in grasps]), order,
                                       seated, select_metric, hand.lower, hand.upper)
        for i in order:
            if seen["seated"] >= want_seated:
                break
            g = grasps[i]
            on = repose_max is not None and reposing(seen["seat_tested"], seen["seated_as_sampled"],
                                                     settings.repose_after, settings.repose_below_rate)
            seat_m, verdict = seat_test(g.T_base, g.q, repose_max if on else seat_max)
            seen["seated_as_sampled"] += int(seat_m < seat_max)
            seen["seat_tested_reposing"] += int(on)
            if on and seat_max <= seat_m < repose_max:  # it moved but stayed in the hand
                g, seat_m, verdict = repose_step(g, seat_m, verdict, top)
                grasps[i] = g
            g.seat_m = seat_m
            if verdict is not None:
                (g.sim_success, g.sim_displacement_m), g.sim_settle_m = verdict, g.seat_m
            seen["seat_tested"] += 1
            seen["seated"] += int(g.seat_m < seat_max)
        seen["seconds_seat"] += time.time() - t

    def enough(grasps) -> bool:  # the tests on the new grasps only, once the accept target is met
        t = time.time()
        seen["balanced"] = int(mark_balanced(grasps, obj, hand, settings, physics.gravity).sum())
        seen["seconds_balance"] += time.time() - t
        if want_seated:
            seat_step(grasps)
        postfix()
        return seen["seated"] >= want_seated and seen["balanced"] >= want_balanced

    grid = object_grid(obj, settings)
    fine = exact_check_hand(hand_name, settings) if repose_max is not None else None
    with contextlib.ExitStack() as stack:
        seat_sim = stack.enter_context(grasp_simulator(obj, hand, physics)) if want_seated else None
        result = sample_grasps(obj, hand_name, n, rng, settings, grid=grid, progress=progress,
                               enough=enough if (want_balanced or want_seated) else None)
        if want_seated and result.accepted:  # the budget may end before the accept target
            seat_step(result.grasps)
    bar.close()
    t_sample = time.time() - t0 - seen["seconds_balance"] - seen["seconds_seat"]
    summary = {
        "object": obj.name, "object_source": obj.source, "hand": hand.name, "seed": seed, "requested": n,
        "candidates": result.candidates, "accepted": result.accepted,
        "acceptance_rate": result.accepted / max(result.candidates, 1),
        "rejected": dict(result.rejected),
        "adapt_floor": hand_adapt_floor(settings, hand_name),
        "approach_classes": {"tried": result.approach_tried.tolist(), "accepted": result.approach_accepted.tolist()},
    }
    if result.accepted == 0:
        reasons = ", ".join(f"{k} {v}" for k, v in result.rejected.most_common(3))
        summary.update({"selected": 0, "seconds": time.time() - t0})
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        raise NgDataError(f"{hand.name} on {obj.name}: 0 accepted after {result.candidates} candidates "
                          f"(main rejection reasons: {reasons}); is the object too big or too small for the hand?")
    if result.accepted < n:
        log.warning("asked for %d grasps but only %d were accepted after %d candidates: keeping %d",
                    n, result.accepted, result.candidates, result.accepted)
    T = np.array([g.T_base for g in result.grasps])
    Q = np.array([g.q for g in result.grasps])
    t_bal = time.time()
    balanced = mark_balanced(result.grasps, obj, hand, settings, physics.gravity)
    t_bal = time.time() - t_bal + seen["seconds_balance"]
    eps = np.full(len(result.grasps), np.nan)  # selection_tiers reads the balanced grasps' only
    if share < 1:  # the selection ranks the balanced grasps by epsilon: the top share's exactly
        idx = np.flatnonzero(balanced)
        eps[idx] = fill_top_quality([result.grasps[i] for i in idx], int(np.ceil(share * len(idx))),
                                    obj.max_radius_m, settings)
    tiers = selection_tiers(balanced, eps, share)
    seated = np.array([g.seat_m is not None and g.seat_m < seat_max for g in result.grasps], bool)
    if seating:  # the seated grasps first, then the tiers as without the seat test
        tiers = np.where(seated, 0, tiers + 1)
    order = farthest_point_selection(T, Q, n, metric=select_metric, lower=hand.lower, upper=hand.upper,
                                     preferred=tiers if settings.select_balanced else None)
    selected = [result.grasps[i] for i in order]
    fill_quality(selected, obj.max_radius_m, settings, linf=True)
    t_phys = time.time()
    unchecked = [g for g in selected if g.sim_success is None]  # the seated ones were checked as they seated
    if physics.enabled and unchecked:
        with grasp_simulator(obj, hand, physics) as sim:
            for g in tqdm(unchecked, desc=f"{obj.name}/{hand.name} physics", unit="grasp", disable=not show_progress,
                          leave=False):
                g.sim_success, g.sim_displacement_m = sim.check(g.T_base, g.q)
                g.sim_settle_m = sim.last_settle_m
    t_phys = time.time() - t_phys + seen["seconds_seated_checks"]
    attrs = {"object": obj.name, "object_source": obj.source, "hand": hand.name, "seed": seed,
             "select_metric": select_metric, "sampler": asdict(settings), "physics": asdict(physics),
             "hand_provenance": hand.provenance}
    write_grasps(out / "grasps.zarr", selected, hand, attrs)
    sim = [g.sim_success for g in selected] if physics.enabled else []
    summary.update({
        "selected": len(selected),
        "epsilon_l1": _quartiles([g.epsilon_l1 for g in selected]),
        "epsilon_median": float(np.median([g.epsilon_l1 for g in selected])),
        "epsilon_linf": _quartiles([g.epsilon_linf for g in selected if g.epsilon_linf is not None]),
        "volume_l1": _quartiles([g.volume_l1 for g in selected]),
        "sim_success_rate": float(np.mean(sim)) if sim else None,
        "balanced_accepted": float(np.mean(balanced)),
        "balanced_selected": float(np.mean([g.squeeze_balanced for g in selected])),
        "quality_share": share,
        "top_quality_selected": float(np.mean(tiers[order] == 0)),
        "epsilon_hulls": int(sum(g.epsilon_l1 is not None for g in result.grasps)),  # of the accepted
        "seat_max_m": seat_max if seating else None,
        "seat_tested": seen["seat_tested"], "seated": seen["seated"],
        "repose_max_m": repose_max, "reposed_tested": seen["reposed_tested"],
        "reposed": int(sum(g.reposed_m is not None for g in result.grasps)),  # seated where they came to
        "repose_rejected": dict(seen["repose_rejected"]), "seat_tested_reposing": seen["seat_tested_reposing"],
        "reposed_selected": int(sum(g.reposed_m is not None for g in selected)),
        "seated_selected": float(np.mean(seated[order])),
        "seconds_balance_test": t_bal, "seconds_seat_test": seen["seconds_seat"] - seen["seconds_seated_checks"],
        "checked_as_seated": len(selected) - len(unchecked),
        "seconds_sampling": t_sample, "seconds_physics": t_phys,
        "candidates_per_second": result.candidates / max(t_sample, 1e-9),
        "settings": asdict(settings), "physics": asdict(physics),
    })
    summary["seconds_to_selected"] = time.time() - t0  # sampled, selected, checked and written
    if sheet:
        from ngdata.sheet import grasp_sheet

        t_sheet = time.time()
        grasp_sheet(obj, hand, selected, out / "sheet.png")
        summary.update({"sheet": str(out / "sheet.png"), "seconds_sheet": time.time() - t_sheet})
    summary["seconds"] = time.time() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def format_summary(s: dict) -> str:
    """A one-screen summary of a sampling run."""
    lines = [
        f"{s['hand']} on {s['object']} (seed {s['seed']})",
        f"  candidates {s['candidates']}, accepted {s['accepted']} ({100 * s['acceptance_rate']:.1f} %), "
        f"selected {s['selected']} of {s['requested']} requested",
    ]
    classes = s.get("approach_classes")
    if s.get("adapt_floor", 1.0) < 1 and classes:
        tried, acc = np.array(classes["tried"]), np.array(classes["accepted"])
        rate = acc[tried > 0] / tried[tried > 0]
        lines.append(f"  adaptive approaches (floor {s['adapt_floor']:g}): accepted {100 * rate.min():.1f}-"
                     f"{100 * rate.max():.1f} % per class; the best class got {100 * tried.max() / tried.sum():.0f} "
                     "% of the candidates")
    if s.get("selected"):
        e = s["epsilon_l1"]
        lines.append(f"  epsilon (L1) median {e['median']:.4f} [q25 {e['q25']:.4f}, q75 {e['q75']:.4f}]")
        if s.get("balanced_accepted") is not None:
            lines.append(f"  squeeze balanced: {100 * s['balanced_accepted']:.0f} % of the accepted, "
                         f"{100 * s['balanced_selected']:.0f} % of the selected")
        if s.get("seat_max_m"):
            lines.append(f"  seat test: {s['seated']} of {s['seat_tested']} tested moved < "
                         f"{1000 * s['seat_max_m']:.0f} mm; {100 * s['seated_selected']:.0f} % of the selected")
            if s.get("repose_max_m"):
                lines.append(f"  re-posed where the squeeze moved them (< {1000 * s['repose_max_m']:.0f} mm, in "
                             f"{s['seat_tested_reposing']} of the seat tests): {s['reposed']} of {s['reposed_tested']} "
                             f"seated; {s['reposed_selected']} selected")
        elif s.get("quality_share", 1.0) < 1:
            lines.append(f"  top {100 * s['quality_share']:.0f} % of the balanced by epsilon: "
                         f"{100 * s['top_quality_selected']:.0f} % of the selected")
        if s.get("sim_success_rate") is not None:
            early = (f" ({s['checked_as_seated']} checked as they seated)" if s.get("checked_as_seated") else "")
            lines.append(f"  physics: {100 * s['sim_success_rate']:.0f} % held in all six gravity directions{early}")
        seat = f", seat tests {s['seconds_seat_test']:.1f} s" if s.get("seat_max_m") else ""
        lines.append(f"  time {s['seconds']:.1f} s (sampling {s['seconds_sampling']:.1f} s at "
                     f"{s['candidates_per_second']:.0f} candidates/s{seat}, physics {s['seconds_physics']:.1f} s)")
    rej = sorted(s["rejected"].items(), key=lambda kv: -kv[1])
    lines.append("  rejected: " + ", ".join(f"{k} {v}" for k, v in rej if v))
    return "\n".join(lines)
