"""Physics engines side by side: the sampler's physics stage and the check's verdicts, MuJoCo and PyBullet.

For every (object, hand) pair, in one run on one machine:

1. the sampler (``ngdata.sample_app.run_sample``, default settings, ``--grasps`` per pair) runs once
   per engine (``physics.engine``), from the same seed: acceptance, held % of the selected grasps,
   and the seconds of its physics (seat tests and checks) per selected grasp;
2. every grasp selected under one engine is checked again in the other, so each engine's verdict is
   known on the same grasps: the verdicts' agreement, and each engine's agreement with the static
   squeeze test (``squeeze_balanced``, an analytic opinion neither engine computes);
3. up to ``--pictures`` grasps on which the engines disagree are drawn, each with the displacement
   per gravity direction in both engines (``<out>/disagreements.png``);
4. with ``--jitter-m`` > 0, how firm each engine's verdicts are: every selected grasp (of both
   engines' selections) is checked again by both engines with the hand moved ``--jitter-m`` in a
   seeded random direction, and the share of verdicts that change is counted per hand and engine. A
   verdict that a sub-millimetre nudge flips says little about the grasp (``--stability-only``
   reads the grasps of an earlier run in ``--out`` instead of sampling again).

Writes ``<out>/engines.json`` (per pair and per hand; git revision, data version, command, machine).

    python bench/engines.py --out bench/results/engines                  # 7 objects x 5 hands
    python bench/engines.py --objects cracker_box --hands fetch,human --grasps 4 --out /tmp/engines
    python bench/engines.py --out bench/results/engines --stability-only --jitter-m 0.0005
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NGDATA_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from meta import run_meta  # noqa: E402

OBJECTS = ("cracker_box", "tomato_soup_can", "mustard_bottle", "pudding_box", "gelatin_box",
           "potted_meat_can", "bleach_cleanser")
HANDS = ("fetch", "panda", "barrett", "allegro", "human")
ENGINES = ("pybullet", "mujoco")


def pair_seed(obj: str, hand: str) -> int:
    return int(np.random.SeedSequence([OBJECTS.index(obj) if obj in OBJECTS else 99, HANDS.index(hand)]).generate_state(1)[0])


def recheck(obj, hand, grasps: dict, engine: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Each grasp of ``grasps`` (read_grasps' arrays) checked by ``engine``: held (K,), displacements
    (K, 6) and the seconds per grasp."""
    from ngdata.physics import PhysicsSettings, grasp_simulator

    held, disp = [], []
    t = time.perf_counter()
    with grasp_simulator(obj, hand, PhysicsSettings(engine=engine)) as sim:
        for T, q in zip(grasps["T_base"], grasps["q"], strict=True):
            ok, d = sim.check(np.asarray(T, float), np.asarray(q, float))
            held.append(ok)
            disp.append(d)
    n = max(len(held), 1)
    return np.array(held, bool), np.array(disp, float).reshape(-1, 6), (time.perf_counter() - t) / n


def run_pair(obj_name: str, hand_name: str, n: int, out: Path) -> dict:
    from ngdata.errors import NgDataError
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.physics import PhysicsSettings
    from ngdata.sample_app import read_grasps, run_sample
    from ngdata.sampler import SamplerSettings

    obj, hand = load_object(obj_name), load_hand(hand_name)
    row = {"object": obj_name, "hand": hand_name}
    grasps = {}
    for engine in ENGINES:
        folder = out / engine / obj_name / hand_name
        try:
            s = run_sample(obj_name, hand_name, n, pair_seed(obj_name, hand_name), folder, SamplerSettings(),
                           PhysicsSettings(engine=engine), sheet=False, show_progress=False)
        except NgDataError as exc:  # no grasp accepted: the row says so
            row[engine] = {"error": str(exc)}
            continue
        selected = max(s["selected"], 1)
        row[engine] = {"candidates": s["candidates"], "accepted": s["accepted"],
                       "acceptance_rate": s["acceptance_rate"], "selected": s["selected"],
                       "held": s["sim_success_rate"], "seated": s.get("seated"), "seat_tested": s.get("seat_tested"),
                       "seconds_physics": s["seconds_physics"], "seconds_seat_test": s["seconds_seat_test"],
                       "seconds_physics_per_grasp": (s["seconds_physics"] + s["seconds_seat_test"]) / selected,
                       "seconds": s["seconds"]}
        grasps[engine] = read_grasps(folder / "grasps.zarr")
    cross = {}
    for engine, g in grasps.items():  # this engine's grasps, checked by both
        other = ENGINES[1 - ENGINES.index(engine)]
        held_other, disp_other, sec = recheck(obj, hand, g, other)
        held_self = np.asarray(g["sim_success"], bool)
        squeeze = np.asarray(g["squeeze_balanced"], bool)
        cross[engine] = {
            "grasps": int(len(held_self)), "held_by": {engine: held_self.tolist(), other: held_other.tolist()},
            "agree": float(np.mean(held_self == held_other)), "held_in_both": float(np.mean(held_self & held_other)),
            "squeeze_balanced": squeeze.tolist(),
            "agree_with_squeeze": {engine: float(np.mean(held_self == squeeze)), other: float(np.mean(held_other == squeeze))},
            f"seconds_per_check_{other}": sec,
            "displacement_m": {engine: np.nan_to_num(np.asarray(g["sim_displacement_m"], float), nan=-1).tolist(),
                               other: np.nan_to_num(disp_other, nan=-1).tolist()},
        }
    row["cross"] = cross
    return row


def per_hand(rows: list[dict]) -> dict:
    """Per hand and engine: acceptance, held % (own grasps), agreement, and physics seconds per grasp."""
    table = {}
    for hand in dict.fromkeys(r["hand"] for r in rows):
        mine = [r for r in rows if r["hand"] == hand]
        entry = {}
        for engine in ENGINES:
            ok = [r[engine] for r in mine if "error" not in r.get(engine, {"error": 1})]
            cr = [r["cross"][engine] for r in mine if engine in r.get("cross", {})]
            other = ENGINES[1 - ENGINES.index(engine)]
            held_self = np.concatenate([c["held_by"][engine] for c in cr]) if cr else np.zeros(0, bool)
            held_other = np.concatenate([c["held_by"][other] for c in cr]) if cr else np.zeros(0, bool)
            squeeze = np.concatenate([c["squeeze_balanced"] for c in cr]) if cr else np.zeros(0, bool)
            entry[engine] = {
                "pairs": len(ok),
                "acceptance_rate": float(np.sum([o["accepted"] for o in ok]) / max(np.sum([o["candidates"] for o in ok]), 1)),
                "held": float(np.mean(held_self)) if len(held_self) else None,
                f"held_by_{other}": float(np.mean(held_other)) if len(held_other) else None,
                "agree": float(np.mean(held_self == held_other)) if len(held_self) else None,
                "agree_with_squeeze": float(np.mean(held_self == squeeze)) if len(held_self) else None,
                f"{other}_agree_with_squeeze": float(np.mean(held_other == squeeze)) if len(held_self) else None,
                "seconds_physics_per_grasp": float(np.sum([o["seconds_physics"] + o["seconds_seat_test"] for o in ok])
                                                   / max(np.sum([o["selected"] for o in ok]), 1)),
                "seconds_physics": float(np.sum([o["seconds_physics"] + o["seconds_seat_test"] for o in ok])),
                "seconds_per_check": float(np.mean([r["cross"][other][f"seconds_per_check_{engine}"] for r in mine
                                                    if other in r.get("cross", {})] or [np.nan])),
            }
        table[hand] = entry
    return table


def stability(rows: list[dict], out: Path, jitter_m: float) -> dict:
    """Per hand and engine: the share of verdicts that change when the hand moves ``jitter_m``
    (one seeded random direction per grasp, the same for both engines)."""
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.sample_app import read_grasps

    flips: dict[str, dict[str, list[bool]]] = {}
    for r in rows:
        obj, hand = load_object(r["object"]), load_hand(r["hand"])
        seen = set()
        for selected_by in ENGINES:
            path = out / selected_by / r["object"] / r["hand"] / "grasps.zarr"
            if not path.exists():
                continue
            g = read_grasps(path)
            keep = [k for k in range(len(g["q"])) if g["T_base"][k].tobytes() not in seen]  # each grasp once
            seen.update(g["T_base"][k].tobytes() for k in keep)
            if not keep:
                continue
            rng = np.random.default_rng([pair_seed(r["object"], r["hand"]), ENGINES.index(selected_by)])
            steps = rng.normal(size=(len(keep), 3))
            moved = np.array(g["T_base"][keep], float)
            moved[:, :3, 3] += jitter_m * steps / np.linalg.norm(steps, axis=1, keepdims=True)
            for engine in ENGINES:
                base, _, _ = recheck(obj, hand, {"T_base": g["T_base"][keep], "q": g["q"][keep]}, engine)
                nudged, _, _ = recheck(obj, hand, {"T_base": moved, "q": g["q"][keep]}, engine)
                flips.setdefault(r["hand"], {}).setdefault(engine, []).extend((base != nudged).tolist())
        print(f"stability {r['object']}/{r['hand']}: " + ", ".join(
            f"{e} {np.mean(v):.3f}" for e, v in flips.get(r["hand"], {}).items()), flush=True)
    return {hand: {e: {"grasps": len(v), "changed": float(np.mean(v))} for e, v in per.items()}
            for hand, per in flips.items()}


def draw_disagreements(rows: list[dict], out: Path, limit: int) -> Path | None:
    """Up to ``limit`` grasps the engines judge differently, drawn with both engines' displacements."""
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.render import hand_scene, render_views, save_png
    from ngdata.sample_app import read_grasps

    tiles, drawn = [], set()
    for r in rows:
        for engine, c in r.get("cross", {}).items():
            other = ENGINES[1 - ENGINES.index(engine)]
            for k in np.flatnonzero(np.array(c["held_by"][engine]) != np.array(c["held_by"][other])):
                if len(tiles) >= limit:
                    break
                g = read_grasps(out / engine / r["object"] / r["hand"] / "grasps.zarr")
                if g["T_base"][k].tobytes() in drawn:  # both engines selected it: draw it once
                    continue
                drawn.add(g["T_base"][k].tobytes())
                hand, obj = load_hand(r["hand"]), load_object(r["object"])
                mm = {e: np.round(1e3 * np.array(c["displacement_m"][e][k]), 0).astype(int).tolist() for e in ENGINES}
                title = (f"{r['object']}/{r['hand']} #{k} ({engine}'s): " + "; ".join(
                    f"{e} {'held' if c['held_by'][e][k] else 'dropped'} {mm[e]} mm" for e in ENGINES))
                tiles.append(render_views(hand_scene(hand, g["q"][k], g["T_base"][k], obj), size=200, title=title))
    if not tiles:
        return None
    width = max(t.shape[1] for t in tiles)
    padded = [np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0)), constant_values=255) for t in tiles]
    return save_png(np.concatenate(padded, axis=0), out / "disagreements.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--hands", default=",".join(HANDS))
    ap.add_argument("--grasps", type=int, default=10, help="grasps per pair and engine")
    ap.add_argument("--pictures", type=int, default=8, help="disagreements to draw")
    ap.add_argument("--out", default="bench/results/engines")
    ap.add_argument("--jitter-m", type=float, default=0.0, help="> 0: the verdicts' stability under this nudge")
    ap.add_argument("--stability-only", action="store_true", help="only the stability test, on --out's grasps")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.stability_only:
        report = json.loads((out / "engines.json").read_text())
        report["stability"] = {"jitter_m": a.jitter_m, "stability_meta": run_meta(),
                               "per_hand": stability(report["pairs"], out, a.jitter_m)}
        (out / "engines.json").write_text(json.dumps(report, indent=1))
        for hand, per in report["stability"]["per_hand"].items():
            print(f"{hand:9s} " + "  ".join(f"{e}: {v['changed']:.3f} of {v['grasps']}" for e, v in per.items()))
        return
    rows = []
    for obj in a.objects.split(","):
        for hand in a.hands.split(","):
            t = time.time()
            rows.append(run_pair(obj, hand, a.grasps, out))
            r = rows[-1]
            cells = [f"{e}: held {r[e].get('held')}, {r[e].get('seconds_physics_per_grasp', float('nan')):.2f} s/grasp"
                     for e in ENGINES if e in r and "error" not in r[e]]
            agree = {e: r["cross"][e]["agree"] for e in r.get("cross", {})}
            print(f"{obj}/{hand} ({time.time() - t:.0f} s): " + "; ".join(cells) + f"; agree {agree}", flush=True)
            (out / "engines.json").write_text(json.dumps({**run_meta(), "grasps_per_pair": a.grasps,
                                                          "per_hand": per_hand(rows), "pairs": rows}, indent=1))
    table = per_hand(rows)
    print("\nhand      engine    accept  held  held(other)  agree  squeeze-agree(own/other)  s/grasp physics")
    for hand, entry in table.items():
        for e, v in entry.items():
            other = ENGINES[1 - ENGINES.index(e)]
            print(f"{hand:9s} {e:9s} {v['acceptance_rate']:.3f}  {v['held'] or 0:.2f}  {v[f'held_by_{other}'] or 0:.2f}"
                  f"         {v['agree'] or 0:.2f}   {v['agree_with_squeeze'] or 0:.2f}/{v[f'{other}_agree_with_squeeze'] or 0:.2f}"
                  f"                 {v['seconds_physics_per_grasp']:.2f}")
    pic = draw_disagreements(rows, out, a.pictures)
    report = {**run_meta(), "grasps_per_pair": a.grasps, "per_hand": table, "pairs": rows,
              "pictures": str(pic) if pic else None}
    if a.jitter_m > 0:
        report["stability"] = {"jitter_m": a.jitter_m, "per_hand": stability(rows, out, a.jitter_m)}
    (out / "engines.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out / 'engines.json'}" + (f" and {pic}" if pic else ""))


if __name__ == "__main__":
    main()
