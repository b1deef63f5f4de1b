"""Auto-grasp's per-step array work, fused: pose the closing fingers' samples, look up their signed
distances, and bound the next synergy step. A Warp kernel on the CPU, with a NumPy reference it is
tested against (as :func:`ngdata.sdfgrid.trilinear_numpy` is for the grid lookup).

One closing step of b candidate hands (:func:`ngdata.sampler.auto_grasp`) needs, per row, only

- each link's smallest clearance: a link within the contact tolerance stops the joints that move
  it (:meth:`FingerSet.stopped`);
- each finger's largest safe step: the smallest, over its samples, of the sample's clearance over
  the speed the active joints move it at per unit synergy step (a revolute joint's lever is the
  sample's distance from the joint's origin, an upper bound of its distance from the axis). A step
  of at most that cannot carry a sample through the surface.

:meth:`FingerSet.step_bounds` computes both in one pass, a thread per row. A sample's exact ratio
is needed only where it could be the finger's smallest: with the lever bound of
:meth:`FingerSet.lever_bounds` (the joint-to-joint distances along the chain, which closing does
not change) its ratio is at least clearance / bound, and where that is no smaller than the
smallest found so far the exact ratio is skipped. The result is the same (tested).
"""

from __future__ import annotations

import threading

import numpy as np

_LOCK = threading.Lock()
_kernels = None
NO_STEP = np.float32(1e30)  # the ratio (and clearance) of what no active joint moves


def _build_kernels():
    """The closing kernel, built once (Warp initialised by :mod:`ngdata.sdf`)."""
    global _kernels
    with _LOCK:
        if _kernels is None:
            from ngdata.sdfgrid import warp_trilinear

            wp, trilinear = warp_trilinear()

            # every array is flat and a thread is a row, looping over its n samples: Warp's CPU code
            # indexes flat arrays an order of magnitude faster than 2-D ones, and a 2-D launch (or
            # one thread per sample) pays an integer division per thread for its indices
            @wp.kernel
            def step_bounds(values: wp.array(dtype=wp.float32), shape: wp.vec3i, lo: wp.vec3, inv_spacing: float,
                            bbox_lo: wp.vec3, bbox_hi: wp.vec3, T: wp.array(dtype=wp.mat44),
                            origins: wp.array(dtype=wp.vec3), L: int, n: int, points: wp.array(dtype=wp.vec3),
                            point_link: wp.array(dtype=wp.int32), point_slot: wp.array(dtype=wp.int32), S: int,
                            point_finger: wp.array(dtype=wp.int32), closing: wp.array(dtype=wp.int32), F: int,
                            active: wp.array(dtype=wp.float32), dof: int, chain_dof: wp.array(dtype=wp.int32),
                            chain_rate: wp.array(dtype=wp.float32), chain_origin: wp.array(dtype=wp.int32),
                            C: int, bound: wp.array(dtype=wp.float32), half_tol: float, no_step: float,
                            out_link: wp.array(dtype=wp.float32), out_finger: wp.array(dtype=wp.float32)):
                i = wp.tid()
                for s in range(S):
                    out_link[i * S + s] = no_step
                for f in range(F):
                    out_finger[i * F + f] = no_step
                for k in range(n):
                    f = point_finger[k]
                    if closing[i * F + f] != 0:
                        p = wp.transform_point(T[i * L + point_link[k]], points[k])
                        d = trilinear(values, shape, lo, inv_spacing, bbox_lo, bbox_hi, p)
                        s = i * S + point_slot[k]
                        out_link[s] = wp.min(out_link[s], d)
                        gap = d - half_tol
                        best = out_finger[i * F + f]
                        # the lever bound gives ratio >= gap / bound (for gap > 0): skip where that
                        # cannot beat the finger's smallest so far
                        if gap <= 0.0 or gap < best * bound[i * n + k]:
                            speed = wp.float32(0.0)
                            for c in range(C):
                                j = chain_dof[k * C + c]
                                if j >= 0:
                                    a = active[i * dof + j]
                                    if a > 0.0:
                                        lever = wp.float32(1.0)  # prismatic: the sample moves at the joint's rate
                                        o = chain_origin[k * C + c]
                                        if o >= 0:
                                            lever = wp.length(p - origins[i * L + o])
                                        speed += a * chain_rate[k * C + c] * lever
                            if speed > 0.0:
                                out_finger[i * F + f] = wp.min(best, gap / speed)

            _kernels = (wp, step_bounds)
    return _kernels


class FingerSet:
    """The samples of some fingers of a (coarse) hand, flattened for the closing kernels.

    ``fingers`` are finger names of ``hand.spec.fingers``. Samples are grouped link after link
    (a link's "slot"), finger after finger; each carries the joints that move it, root-most first
    (up to C, padded with -1): the dof, ``|rate x mimic multiplier|`` and the frame whose origin is
    the joint's (the joint's child link; -1 for a prismatic joint).
    """

    def __init__(self, hand, fingers: list[str]):
        tree = hand.tree
        pts, link_of, finger_of, chains, link_starts, finger_starts, finger_ends, stops = ([] for _ in range(8))
        self.masks = np.zeros((len(fingers), hand.dof), bool)  # (F, dof) each finger's closing joints
        self.rate = np.zeros(hand.dof)  # (dof,) the fingers' closing rates together
        n = 0
        for fi, name in enumerate(fingers):
            rate = hand.synergy_vector(name)
            self.masks[fi] = rate != 0
            self.rate += rate
            finger_starts.append(n)
            f = next(f for f in hand.spec.fingers if f.name == name)
            for link_name in f.links:
                if link_name not in hand.link_meshes:
                    continue
                lk = tree.link_index[link_name]
                idx = np.flatnonzero(hand.surface_link_ids == lk)
                if not len(idx):
                    continue
                chain = [(d, abs(rate[d] * m), -1 if kind == "prismatic" else
                          tree.link_index[tree.joints[tree.joint_index[jn]].child])
                         for d, m, jn, kind in tree.link_dofs(link_name) if rate[d] != 0]
                stop = np.zeros(hand.dof, bool)
                stop[[d for d, _, _ in chain]] = True
                pts.append(hand.surface_points_link[idx])
                link_of.append(np.full(len(idx), lk))
                finger_of.append(np.full(len(idx), fi))
                chains += [chain] * len(idx)
                link_starts.append(n)
                stops.append(stop)
                n += len(idx)
            finger_ends.append(n)
        self.n = n
        self.points = (np.concatenate(pts) if pts else np.zeros((0, 3))).astype(np.float32)  # (n, 3) link frames
        self.point_link = (np.concatenate(link_of) if link_of else np.zeros(0)).astype(np.int32)  # (n,)
        self.point_finger = (np.concatenate(finger_of) if finger_of else np.zeros(0)).astype(np.int32)  # (n,)
        sizes = np.diff(np.append(link_starts, n)).astype(int)
        self.point_slot = np.repeat(np.arange(len(link_starts)), sizes).astype(np.int32)  # (n,) link slot
        C = max([len(c) for c in chains], default=0) or 1
        self.chain_dof = np.full((n, C), -1, np.int32)
        self.chain_rate = np.zeros((n, C), np.float32)
        self.chain_origin = np.full((n, C), -1, np.int32)
        for k, chain in enumerate(chains):
            for c, (d, r, o) in enumerate(chain):
                self.chain_dof[k, c], self.chain_rate[k, c], self.chain_origin[k, c] = d, r, o
        self.link_starts = np.array(link_starts, np.intp)  # (links,) first sample of each link
        self.link_stops = np.array(stops, bool).reshape(len(stops), hand.dof)  # (links, dof)
        self.finger_starts = np.array(finger_starts, np.intp)  # (F,)
        self.has_samples = np.array(finger_ends, np.intp) > self.finger_starts  # (F,)
        self._static = None

    def closing(self, active: np.ndarray) -> np.ndarray:
        """(b, F) which fingers still close: any of their joints ``active`` (b, dof)."""
        return (np.asarray(active, np.float32) @ self.masks.T.astype(np.float32)) > 0

    def posed(self, T: np.ndarray) -> np.ndarray:
        """(b, n, 3) the samples posed by link frames ``T`` (b, L, 4, 4)."""
        Tk = np.asarray(T)[:, self.point_link]  # (b, n, 4, 4)
        return (Tk[..., :3, :3] @ self.points[None, :, :, None])[..., 0] + Tk[..., :3, 3]

    def lever_bounds(self, T: np.ndarray) -> np.ndarray:
        """(b, n) an upper bound of each sample's speed per unit synergy step with every closing
        joint active, valid for as long as only the closing joints move: the sum over its chain of
        rate x (the distances from the joint's origin to the next joint's, and so on, to the
        sample; a prismatic joint's rate itself), measured at link frames ``T`` (b, L, 4, 4). A chain
        with both kinds (whose distances change) gets an infinite bound: its samples are never
        skipped."""
        T = np.asarray(T, np.float32)
        first = self.link_starts  # a link's chain is that of its first sample
        used = self.chain_dof[first] >= 0  # (S, C)
        prismatic = used & (self.chain_origin[first] < 0)
        revolute = used & ~prismatic
        o = T[:, :, :3, 3][:, np.maximum(self.chain_origin[first], 0)]  # (b, S, C, 3) the joints' origins
        between = np.linalg.norm(np.diff(o, axis=2), axis=-1) * (revolute[:, 1:] & revolute[:, :-1])  # (b, S, C-1)
        tail = np.concatenate([np.cumsum(between[..., ::-1], axis=-1)[..., ::-1],
                               np.zeros(between.shape[:2] + (1,))], axis=-1)  # joint c -> the chain's last joint
        last = np.maximum(used.sum(axis=1) - 1, 0)  # (S,)
        p = self.posed(T)
        to_sample = np.linalg.norm(p - o[:, self.point_slot, last[self.point_slot]], axis=-1)  # (b, n)
        rate = self.chain_rate[first]
        slot = self.point_slot
        bound = ((tail * rate * revolute).sum(axis=-1)[:, slot] + to_sample * (rate * revolute).sum(axis=1)[slot]
                 + (rate * prismatic).sum(axis=1)[slot])  # a prismatic joint moves its samples at its rate
        mixed = prismatic.any(axis=1) & revolute.any(axis=1)
        bound[:, mixed[slot]] = np.inf
        return (bound * (1 + 1e-5) + 1e-9).astype(np.float32)  # a float32 margin

    def step_bounds(self, grid, T: np.ndarray, active: np.ndarray, bound: np.ndarray, contact_tol_m: float,
                    use_numpy: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Each link's smallest clearance (b, links) and each finger's largest safe step (b, F):
        the smallest (clearance - tol / 2) / speed of its samples under ``active`` (b, dof), float32,
        for link frames ``T`` (b, L, 4, 4) in the object frame; ``bound`` (b, n) from
        :meth:`lever_bounds`. Fingers none of whose joints are active are skipped: their links'
        clearance and their step are :data:`NO_STEP` (never touching, never limiting)."""
        T = np.ascontiguousarray(T, np.float32)
        act = np.ascontiguousarray(active, np.float32)
        b, S, F = len(T), len(self.link_starts), len(self.masks)
        if use_numpy or b == 0 or self.n == 0:
            return step_bounds_numpy(grid, self, T, act, contact_tol_m)
        wp, kernel = _build_kernels()
        out_link = np.empty((b, S), np.float32)
        out_finger = np.empty((b, F), np.float32)
        if self._static is None:  # Warp views of the set's own arrays, made once
            self._static = [_wp(wp, a, t) for a, t in (
                (self.points, wp.vec3), (self.point_link, wp.int32), (self.point_slot, wp.int32),
                (self.point_finger, wp.int32), (self.chain_dof.ravel(), wp.int32),
                (self.chain_rate.ravel(), wp.float32), (self.chain_origin.ravel(), wp.int32))]
        points, point_link, point_slot, point_finger, chain_dof, chain_rate, chain_origin = self._static
        wp.launch(kernel, dim=b, device="cpu", inputs=[
            *grid.warp_args(), _wp(wp, T.reshape(-1, 4, 4), wp.mat44),
            _wp(wp, np.ascontiguousarray(T[..., :3, 3]).reshape(-1, 3), wp.vec3), T.shape[1], self.n,
            points, point_link, point_slot, S, point_finger,
            _wp(wp, self.closing(act).astype(np.int32).ravel(), wp.int32), F, _wp(wp, act.ravel(), wp.float32),
            act.shape[1], chain_dof, chain_rate, chain_origin, self.chain_dof.shape[1],
            _wp(wp, np.ascontiguousarray(bound, np.float32).ravel(), wp.float32), 0.5 * contact_tol_m,
            float(NO_STEP), _wp(wp, out_link.ravel(), wp.float32), _wp(wp, out_finger.ravel(), wp.float32)])
        return out_link, out_finger

    def stopped(self, link_clearance: np.ndarray, contact_tol_m: float) -> np.ndarray:
        """(b, dof) the joints stopped by a touching link: one whose smallest clearance (b, links)
        is within ``contact_tol_m``."""
        touching = np.asarray(link_clearance) <= contact_tol_m
        return (touching.astype(np.float32) @ self.link_stops.astype(np.float32)) > 0


def _wp(wp, a: np.ndarray, dtype):
    """A Warp view of a C-contiguous NumPy array (no copy); vector and matrix dtypes take the
    trailing dimensions."""
    return wp.array(a, dtype=dtype, device="cpu", copy=False)


def step_bounds_numpy(grid, fs: FingerSet, T: np.ndarray, active: np.ndarray,
                      contact_tol_m: float) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`FingerSet.step_bounds` in NumPy (every sample's exact ratio)."""
    from ngdata.sdfgrid import trilinear_numpy

    T = np.asarray(T, np.float32)
    b = len(T)
    S, F = len(fs.link_starts), len(fs.masks)
    if fs.n == 0:
        return np.full((b, S), NO_STEP, np.float32), np.full((b, F), NO_STEP, np.float32)
    p = fs.posed(T)
    closing = fs.closing(active)[:, fs.point_finger]  # (b, n)
    d = np.where(closing, trilinear_numpy(grid, p), NO_STEP)
    speed = np.zeros((b, fs.n))
    for c in range(fs.chain_dof.shape[1]):
        j, o = fs.chain_dof[:, c], fs.chain_origin[:, c]
        a = np.where(j >= 0, np.asarray(active)[:, np.maximum(j, 0)], 0.0)  # (b, n)
        origin = T[:, :, :3, 3][:, np.maximum(o, 0)]  # (b, n, 3)
        lever = np.where(o >= 0, np.linalg.norm(p - origin, axis=-1), 1.0)
        speed += a * fs.chain_rate[:, c] * lever
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(closing & (speed > 0), (d - 0.5 * contact_tol_m) / speed, NO_STEP)
    link_min = np.minimum.reduceat(d, fs.link_starts, axis=1)
    finger_min = np.full((b, F), NO_STEP)
    has = fs.has_samples
    finger_min[:, has] = np.minimum.reduceat(ratio, fs.finger_starts[has], axis=1)
    return link_min.astype(np.float32), finger_min.astype(np.float32)
