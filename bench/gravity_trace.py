"""Could a gravity test end before its second? Traces of stored grasps' tests, and stopping rules on them.

Each stored grasp of ``--grasps <folder>/<object>/<hand>/grasps.zarr`` is checked again with every
gravity test run in full (``physics.stop_at_rest=false``; a test still ends at its 2 cm drop). At
each of a test's looks (every ``physics.DROP_CHECK_S``) the trace keeps the object's displacement
from its settled position, its speed and its angular speed. A stopping rule that decides at the
looks can then be replayed on the traces exactly, since every test starts from the same saved state:

- ``full``: none (the reference);
- ``rest``: the physics check's own rule (two looks in a row below ``physics.rest_speed_m_s`` and
  ``rest_spin_rad_s``);
- ``bound f/frac/n``: ``rest``, or also stop once ``moved + f x speed x (time left) < frac x 2 cm``
  for ``n`` looks in a row: "even at its current speed it would stay well inside the limit".

Per rule: the simulated seconds the tests would take and the verdicts that differ from the tests run
in full. A rule that stops sooner calls a grasp held whose object slips after it stopped.

    python bench/gravity_trace.py --hands human --grasps bench/results/adapt/new/grasps --part 0/2
    python bench/gravity_trace.py --hands human --grasps bench/results/adapt/new/grasps --part 1/2
    python bench/gravity_trace.py --analyse bench/results/gravity_trace_human_0of2.json,bench/results/gravity_trace_human_1of2.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("NGDATA_THREADS", "1")

from ngdata.physics import REST_LOOKS, PhysicsSettings  # noqa: E402  (after the thread setting)

_DEFAULTS = PhysicsSettings()  # the rules replay the physics check's own limits
LIMIT_M = _DEFAULTS.max_displacement_m
DURATION_S = _DEFAULTS.duration_s
REST = (_DEFAULTS.rest_speed_m_s, _DEFAULTS.rest_spin_rad_s)
FULL = "full"  # the rule that never stops a test before its second (the reference)
RULES = [FULL, None, (4, 0.5, 3), (4, 0.5, 2), (2, 0.5, 2), (2, 0.5, 1), (1, 0.5, 1)]


def trace_pair(grasps: Path, obj_name: str, hand_name: str) -> dict:
    """Every stored grasp's six tests in full: per grasp, per direction, rows (t s, moved m, speed m/s,
    spin rad/s) at the looks, and the test's final displacement (m; NaN where a drop ended the check)."""
    import numpy as np
    import zarr

    import ngdata.physics as physics
    from ngdata.hands.specs import load_hand
    from ngdata.objects import load_object

    g = zarr.open_group(str(grasps / obj_name / hand_name / "grasps.zarr"), mode="r")
    settings = physics.PhysicsSettings(stop_at_rest=False)
    t0, traces, finals = time.time(), [], []
    with physics.GraspSimulator(load_object(obj_name), load_hand(hand_name), settings) as sim:
        pb, cid = sim.pb, sim.cid
        rows: list[list[list[float]]] = []

        def look(k: int, t: float, settled) -> None:
            while len(rows) <= k:
                rows.append([])
            pos = np.array(pb.getBasePositionAndOrientation(sim.obj_id, physicsClientId=cid)[0])
            v, w = pb.getBaseVelocity(sim.obj_id, physicsClientId=cid)
            rows[k].append([t, float(np.linalg.norm(pos - settled)), float(np.linalg.norm(v)),
                            float(np.linalg.norm(w))])

        sim.look_hook = look
        for T, q in zip(g["T_base"][:], g["q"][:], strict=True):
            rows.clear()
            _, disp = sim.check(np.array(T, float), q)
            traces.append([list(r) for r in rows] + [[] for _ in range(len(disp) - len(rows))])
            finals.append([float(d) if np.isfinite(d) else -1.0 for d in disp])
    return {"object": obj_name, "hand": hand_name, "traces": traces, "final_m": finals,
            "stored": np.asarray(g["sim_success"][:], bool).tolist(), "seconds": time.time() - t0}


def replay(rows: list, final_m: float, rule) -> tuple[bool, float]:
    """(held, simulated seconds) of one gravity test under a stopping rule: FULL, None (``rest``)
    or (f, frac, n) (``bound``)."""
    rest = bound = 0
    for t, moved, v, w in rows:
        if moved >= LIMIT_M:
            return False, t
        if rule == FULL:
            continue
        rest = rest + 1 if v < REST[0] and w < REST[1] else 0
        if rest >= REST_LOOKS:
            return True, t
        if rule is not None:
            f, frac, n = rule
            bound = bound + 1 if moved + f * v * (DURATION_S - t) < frac * LIMIT_M else 0
            if bound >= n:
                return True, t
    return 0 <= final_m < LIMIT_M, DURATION_S


def replay_grasp(tests: list, finals: list, rule) -> tuple[bool, float]:
    """(held, simulated seconds) of one grasp's tests (the check ends at its first drop)."""
    seconds = 0.0
    for rows, final_m in zip(tests, finals, strict=True):
        if not rows and final_m < 0:
            break  # not reached
        held, t = replay(rows, final_m, rule)
        seconds += t
        if not held:
            return False, seconds
    return True, seconds


def late_slips(pairs: list[dict], after_s: float = 0.45) -> dict:
    """Tests that ran past ``after_s`` and then dropped, against those held: the largest speed (mm/s)
    each had between 0.15 and 0.35 s."""
    import numpy as np

    held, late = [], []
    for p in pairs:
        for tests, finals in zip(p["traces"], p["final_m"], strict=True):
            for rows, final_m in zip(tests, finals, strict=True):
                early = [v for t, _, v, _ in rows if 0.15 < t < 0.35]
                if len(early) < 2:
                    continue
                dropped = final_m < 0 or final_m >= LIMIT_M
                if dropped and rows[-1][0] >= after_s:
                    late.append(max(early) * 1e3)
                elif not dropped:
                    held.append(max(early) * 1e3)
    held, late = np.array(held), np.array(late)
    return {"tests_held": int(len(held)), "tests_dropped_late": int(len(late)),
            "late_speed_mm_s": sorted(np.round(late, 1).tolist()),
            "share_below": {str(s): {"held": float(np.mean(held < s)), "late": float(np.mean(late < s)) if len(late)
                                     else None} for s in (1, 2, 4, 8)}}


def analyse(pairs: list[dict]) -> dict:
    rows = []
    for rule in RULES:
        name = FULL if rule == FULL else "rest" if rule is None else "bound {}/{}/{}".format(*rule)
        row = {"rule": name, "simulated_s": 0.0, "grasps": 0, "changed": 0, "dropped_called_held": 0, "per_pair": {}}
        for p in pairs:
            full = [replay_grasp(t, f, FULL) for t, f in zip(p["traces"], p["final_m"], strict=True)]
            got = [replay_grasp(t, f, rule) for t, f in zip(p["traces"], p["final_m"], strict=True)]
            changed = sum(a[0] != b[0] for a, b in zip(full, got, strict=True))
            slips = sum(b[0] and not a[0] for a, b in zip(full, got, strict=True))
            seconds = sum(b[1] for b in got)
            row["per_pair"][p["object"]] = {"simulated_s": seconds, "changed": changed}
            row["simulated_s"] += seconds
            row["grasps"] += len(got)
            row["changed"] += changed
            row["dropped_called_held"] += slips
        rows.append(row)
    return {"rules": rows, "late_slips": late_slips(pairs)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hands", default="human")
    ap.add_argument("--objects", default=None, help="comma-separated (default: every stored object)")
    ap.add_argument("--grasps", default="bench/results/adapt/new/grasps", help="folder of <object>/<hand>/grasps.zarr")
    ap.add_argument("--part", default="0/1", help="i/k: every k-th pair from the i-th, to run k processes side by side")
    ap.add_argument("--analyse", default=None, help="comma-separated trace files to replay the rules on (no tracing)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.analyse:
        pairs = [p for f in args.analyse.split(",") for p in json.loads(Path(f).read_text())["pairs"]]
        report = analyse(pairs)
        out = Path(args.out or "bench/results/gravity_trace.json")
        out.write_text(json.dumps(report, indent=1))
        for r in report["rules"]:
            print(f"{r['rule']:14s} simulated {r['simulated_s']:6.0f} s  verdicts changed {r['changed']} of "
                  f"{r['grasps']} ({r['dropped_called_held']} drops called held)")
        print(json.dumps(report["late_slips"]))
        print(f"wrote {out}")
        return
    grasps = Path(args.grasps)
    i, k = (int(x) for x in args.part.split("/"))
    hands = args.hands.split(",")
    objects = args.objects.split(",") if args.objects else sorted(p.name for p in grasps.iterdir() if p.is_dir())
    todo = [(o, h) for h in hands for o in objects if (grasps / o / h / "grasps.zarr").exists()][i::k]
    out = Path(args.out or f"bench/results/gravity_trace_{'-'.join(hands)}_{i}of{k}.json")
    pairs = []
    for o, h in todo:
        pairs.append(trace_pair(grasps, o, h))
        print(f"{o} {h}: {len(pairs[-1]['traces'])} grasps traced in {pairs[-1]['seconds']:.0f} s", flush=True)
        out.write_text(json.dumps({"pairs": pairs}))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
