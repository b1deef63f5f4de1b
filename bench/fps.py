"""Farthest-point sampling: ``ngdata.fps.farthest_point_sampling`` (numpy) against ``fpsample.fps_sampling``.

At the project's sizes, in one run on one machine, the two timed in turn on the same float32 points:

- ``grasps_*``: ``farthest_point_selection(metric="position")``, FPS over the hand-base translations
  (metres) of the accepted grasps: a few hundred (``accept_factor`` 4 x 60 grasps) to a few thousand
  candidates, k = 60 (``grasps_per_hand`` of the paper preset), and one full ordering (k = N);
- ``contact_16384_k2048``: ``ngdata.contact.object_point_set``, 2048 points (``contact.points``) out
  of 8 x 2048 area-uniform surface samples (metres);
- ``big_*``: bigger clouds than the project uses.

Per case: the best and the median of ``--repeats`` timings (seconds) of each, the ratio ours /
fpsample of the bests, and whether the indices are identical. Prints a table; writes JSON with the
git revision, data version, command and machine (``--out``). Without fpsample, times ours alone.

    python bench/fps.py --out bench/results/fps.json
    python bench/fps.py --repeats 3 --no-big --out /tmp/fps.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

# (name, N points, k samples, kind of points)
CASES = [
    ("grasps_240_k60", 240, 60, "grasps"),
    ("grasps_240_k240", 240, 240, "grasps"),
    ("grasps_1000_k60", 1000, 60, "grasps"),
    ("grasps_3000_k60", 3000, 60, "grasps"),
    ("contact_16384_k2048", 16384, 2048, "surface"),
]
BIG = [
    ("big_200000_k2048", 200_000, 2048, "surface"),
    ("big_1000000_k256", 1_000_000, 256, "surface"),
]


def points(n: int, kind: str, seed: int) -> np.ndarray:
    """(n, 3) float32 metres: grasp translations around a 5 cm object, or points on a 5 cm sphere."""
    rng = np.random.default_rng(seed)
    if kind == "grasps":
        return (rng.normal(size=(n, 3)) * 0.08).astype(np.float32)
    p = rng.normal(size=(n, 3))
    return (0.05 * p / np.linalg.norm(p, axis=1, keepdims=True)).astype(np.float32)


def timed(fn, *args, **kwargs) -> tuple[float, np.ndarray]:
    """Seconds of one call of ``fn(*args, **kwargs)`` and its indices (int64)."""
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - t, np.asarray(out, np.int64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="timings per case and implementation (best and median kept)")
    ap.add_argument("--big-repeats", type=int, default=2, help="the same for the big cases")
    ap.add_argument("--no-big", action="store_true", help="only the project's sizes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench/results/fps.json")
    args = ap.parse_args()
    from importlib.metadata import version

    from meta import run_meta

    from ngdata.fps import farthest_point_sampling

    try:
        import fpsample

        fps_version = version("fpsample")
    except ImportError:
        fpsample, fps_version = None, None

    rows = []
    cases = [(c, args.repeats) for c in CASES] + ([] if args.no_big else [(c, args.big_repeats) for c in BIG])
    print(f"{'case':<22}{'N':>9}{'k':>6}{'ours best s':>14}{'ours med s':>12}{'fpsample best s':>17}"
          f"{'fpsample med s':>16}{'ours/fps':>10}  identical")
    for (name, n, k, kind), reps in cases:
        pts = points(n, kind, args.seed)
        farthest_point_sampling(pts[:64], 8)  # warm the code paths
        ours_t, ours_i = [], None
        ref_t, ref_i = [], None
        for _ in range(reps):  # interleaved, so that load from other jobs hits both alike
            t, ours_i = timed(farthest_point_sampling, pts, k, start=0)
            ours_t.append(t)
            if fpsample is not None:
                t, ref_i = timed(fpsample.fps_sampling, pts, k, start_idx=0)
                ref_t.append(t)
        row = {"case": name, "n_points": n, "k": k, "dims": 3, "dtype": "float32", "repeats": reps,
               "ours_s": {"best": min(ours_t), "median": statistics.median(ours_t), "all": ours_t}}
        if fpsample is not None:
            row["fpsample_s"] = {"best": min(ref_t), "median": statistics.median(ref_t), "all": ref_t}
            row["ratio_ours_over_fpsample_best"] = min(ours_t) / min(ref_t)
            row["identical_indices"] = bool(np.array_equal(ours_i, ref_i))
        rows.append(row)
        if fpsample is not None:
            ref = row["fpsample_s"]
            fb = f"{ref['best']:>17.5f}{ref['median']:>16.5f}{row['ratio_ours_over_fpsample_best']:>10.2f}"
        else:
            fb = f"{'-':>17}{'-':>16}{'-':>10}"
        print(f"{name:<22}{n:>9}{k:>6}{min(ours_t):>14.5f}{statistics.median(ours_t):>12.5f}{fb}  "
              f"{row.get('identical_indices', '-')}", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({**run_meta(), "numpy": np.__version__, "fpsample": fps_version,
                               "implementation": "ngdata.fps.farthest_point_sampling", "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
