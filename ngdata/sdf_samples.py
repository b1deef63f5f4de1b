"""SDF samples of a grasp scene: query points with their object and hand signed distances.

Everything here is in **normalised units** (``x_n = (x_m - offset) / scale``, distances divided by
``scale``; see :func:`ngdata.contact.scene_normalisation`), the frame the model is trained in.

Sampling (:func:`sample_scene_sdf`): ``near_fraction`` (95 %) of the queries are surface points
perturbed by isotropic Gaussian noise, half seeded from the object's surface and half from the hand's,
each with one of two standard deviations (``sigmas``) in equal shares; the rest are uniform in the
unit sphere. ``shell_fraction`` > 0 (off by default, the paper's draw) takes that share of the
queries out of the near ones and draws them from the hand's surface (``shell_from=hand``) or from
both surfaces in equal halves (``both``) with the wider ``shell_sigma``: the free space a few
centimetres around the surfaces, which the two near scales rarely reach and where an under-sampled
output bulges (docs/notes/2026-12-22-hand-channel.md). The returned samples are balanced: the
first half are *inside* (object SDF < 0 or hand SDF < 0), the second half *outside* both, each half
keeping the near / shell / uniform shares.

Two ways to get the signed distances (``method``):

- ``mesh`` (default): exact, to the watertight object mesh and the posed watertight hand mesh;
- ``pointcloud``: the paper's way, from the rendered clouds: distance to the nearest cloud point,
  sign by a vote of the ``k`` nearest points' normals (:func:`pointcloud_sdf`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SDFSettings:
    """How SDF samples are drawn (``sdf.*`` in the build config)."""

    num_samples: int = 40000  # per scene, even
    near_fraction: float = 0.95  # share perturbed from the surfaces; the rest uniform in the unit sphere
    sigmas: list[float] = field(default_factory=lambda: [0.025, 0.0025])  # normalised units, two shares
    shell_fraction: float = 0.0  # share seeded from the hand's surface with shell_sigma (taken from the
    # near share); 0: the paper's draw
    shell_sigma: float = 0.06  # normalised units
    shell_from: str = "hand"  # hand: seeded from the hand's surface only; both: half from the object's
    method: str = "mesh"  # mesh | pointcloud
    vote_k: int = 32  # pointcloud method: normals voting on the sign


def uniform_in_ball(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points uniform in the unit ball."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.random((n, 1)) ** (1 / 3)


def pointcloud_sdf(points: np.ndarray, normals: np.ndarray, queries: np.ndarray, k: int = 32) -> np.ndarray:
    """(Q,) signed distance of ``queries`` to a cloud with outward ``normals``.

    Magnitude: distance to the nearest cloud point; sign: majority of ``sign((q - p_i) . n_i)`` over
    the ``k`` nearest points ``p_i`` (negative inside).
    """
    from scipy.spatial import cKDTree

    if len(points) == 0:
        raise ValueError("pointcloud_sdf: the cloud is empty")
    k = min(k, len(points))
    dist, idx = cKDTree(points).query(queries, k=k, workers=-1)
    dist, idx = dist.reshape(len(queries), k), idx.reshape(len(queries), k)
    side = np.einsum("qkc,qkc->qk", queries[:, None, :] - points[idx], normals[idx])
    sign = np.where(np.sum(np.sign(side), axis=1) >= 0, 1.0, -1.0)
    return sign * dist[:, 0]


def sample_scene_sdf(object_surface: np.ndarray, hand_surface: np.ndarray, sdf_object, sdf_hand,
                     rng: np.random.Generator, settings: SDFSettings | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Balanced SDF samples of one scene (normalised units).

    ``object_surface`` / ``hand_surface``: (M, 3) surface points to perturb. ``sdf_object`` and
    ``sdf_hand``: callables (Q, 3) -> (Q,) signed distances. Returns ``xyz`` (N, 3) float32 and
    ``sdf`` (N, 2) float32 (object, hand), first N/2 inside, last N/2 outside.
    """
    s = settings or SDFSettings()
    n = int(s.num_samples)
    if n < 2 or n % 2:
        raise ValueError(f"sdf.num_samples={n}: must be an even number >= 2")
    if not 0 <= s.near_fraction <= 1:
        raise ValueError(f"sdf.near_fraction={s.near_fraction}: must be in [0, 1]")
    if not 0 <= s.shell_fraction <= s.near_fraction:
        raise ValueError(f"sdf.shell_fraction={s.shell_fraction}: must be in [0, sdf.near_fraction]")
    if s.shell_fraction > 0 and not s.shell_sigma > 0:
        raise ValueError(f"sdf.shell_sigma={s.shell_sigma}: must be > 0")
    if s.shell_from not in ("hand", "both"):
        raise ValueError(f"sdf.shell_from={s.shell_from!r}: use hand or both")
    half = n // 2
    want = {"near": int(round(half * s.near_fraction))}
    want["uniform"] = half - want["near"]
    shell = int(round(half * s.shell_fraction))
    if shell:  # only then: a store built without a shell draws exactly as before
        want = {"near": want["near"] - shell, "shell": shell, "uniform": want["uniform"]}
    pools = {(kind, inside): [] for kind in want for inside in (True, False)}
    have = {key: 0 for key in pools}

    def seeds(m: int) -> np.ndarray:
        """(m, 3) surface points, half the object's and half the hand's, mixed: pools are cut in draw
        order, so object- and hand-seeded points must not come in blocks."""
        src = np.concatenate([object_surface[rng.integers(len(object_surface), size=m - m // 2)],
                              hand_surface[rng.integers(len(hand_surface), size=m // 2)]])
        return src[rng.permutation(m)]

    def draw(kind: str, m: int) -> np.ndarray:
        if kind == "uniform":
            return uniform_in_ball(m, rng)
        if kind == "shell":
            src = hand_surface[rng.integers(len(hand_surface), size=m)] if s.shell_from == "hand" else seeds(m)
            return src + rng.normal(size=(m, 3)) * s.shell_sigma
        src = seeds(m)
        sig = np.where(rng.random(m) < 0.5, s.sigmas[0], s.sigmas[1])[:, None]
        return src + rng.normal(size=(m, 3)) * sig

    for kind, need in want.items():
        batch = max(int(2.5 * need), 1024)  # near: about half come out inside; uniform: resized below
        for _ in range(200):
            if all(have[(kind, ins)] >= need for ins in (True, False)):
                break
            q = draw(kind, batch)
            d = np.stack([sdf_object(q), sdf_hand(q)], axis=1)
            inside = (d < 0).any(axis=1)
            for ins in (True, False):
                m = inside == ins
                if have[(kind, ins)] < need and m.any():
                    pools[(kind, ins)].append((q[m], d[m]))
                    have[(kind, ins)] += int(m.sum())
            # next batch: enough for the scarcer side at the rate just seen (+20 %), at least 1024
            rates = [max(float(np.mean(inside == ins)), 1e-3) for ins in (True, False)]
            short = [max(need - have[(kind, ins)], 0) / r for ins, r in zip((True, False), rates, strict=True)]
            batch = int(min(max(1.2 * max(short), 1024), 2_000_000))
        else:
            raise RuntimeError(f"could not balance {kind} SDF samples inside/outside after 200 rounds")
    xyz, sdf = [], []
    for ins in (True, False):
        for kind, need in want.items():
            if need == 0:
                continue
            q = np.concatenate([p[0] for p in pools[(kind, ins)]])[:need]
            d = np.concatenate([p[1] for p in pools[(kind, ins)]])[:need]
            xyz.append(q)
            sdf.append(d)
    return np.concatenate(xyz).astype(np.float32), np.concatenate(sdf).astype(np.float32)
