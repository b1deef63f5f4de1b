"""Side-by-side table of training runs of one object: hand-channel diagnostics and Table 1 rows.

For each run folder (``ngmodel train`` output, evaluated by ``ngmodel eval`` into ``<run>/eval``):
the last epoch's inside recall and precision of the hand output, its L1 by distance to the skin,
the train-row Chamfer from training (``metrics.json``), and the evaluation's test and train rows
(``results.json``: 1,000,000 queries), each Chamfer cell also as a multiple of the exact-SDF row
(``--oracle``: a results.json whose ``oracle`` row is filled, e.g. an evaluation run without
``chamfer.oracle=false`` of the same store and object).

    python bench/hand_channel.py outputs/h40/base outputs/h40/far25 --names paper-draw far_share=0.25 \\
        --oracle outputs/train/cb38/cpu_fp32/eval_paper/results.json --out bench/results/hand_channel.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _row(run: Path, name: str, oracle: dict | None) -> dict:
    m = json.loads((run / "metrics.json").read_text())
    ev = run / "eval" / "results.json"
    r = json.loads(ev.read_text()) if ev.exists() else None
    out = {"name": name, "run": str(run), "seconds": m["seconds"], "epochs": m["epochs"],
           "inside_recall_hand": m["final_inside_recall"].get("hand"),
           "inside_precision_hand": m.get("final_inside_precision", {}).get("hand"),
           "hand_l1_by_skin_distance": m.get("final_hand_l1_by_skin_distance"),
           "train_chamfer_training": m.get("train_chamfer"), "train_chamfer_queries": m.get("train_chamfer_queries")}
    if r:
        out["test"] = {k: v for k, v in r["test"].items() if k != "empty"}
        out["train"] = {k: v for k, v in r["train"].items() if k != "empty"}
        if oracle:
            out["test_over_exact"] = {k: r["test"][k] / oracle[k] for k in oracle if k.startswith("cd_")}
            out["train_over_exact"] = {k: r["train"][k] / oracle[k] for k in oracle if k.startswith("cd_")}
            out["near_z_over_near_gt"] = r["test"]["near_z"] / r["test"]["near_gt"]
    return out


def markdown(rows: list[dict], oracle: dict | None) -> str:
    cols = [k for k in (rows[0].get("test") or {}) if k.startswith("cd_")]
    head = "| run | row | " + " | ".join(c[3:] for c in cols) + " | Near Z | Near GT |"
    lines = [head, "|" + "---|" * (len(cols) + 4)]
    if oracle:
        lines.append("| exact SDF | test | " + " | ".join(f"{oracle[c]:.2f}" for c in cols) + " | | |")
    for r in rows:
        for split in ("test", "train"):
            if split not in r:
                continue
            t = r[split]
            ratio = r.get(f"{split}_over_exact", {})
            cells = [f"{t[c]:.2f}" + (f" ({ratio[c]:.1f}x)" if c in ratio else "") for c in cols]
            lines.append(f"| {r['name']} | {split} | " + " | ".join(cells) + f" | {t['near_z']:.2f} | {t['near_gt']:.2f} |")
    lines.append("")
    lines.append("| run | hand inside recall | hand inside precision | hand L1 skin / near / far | train-row CD in training "
                 "(hands) | seconds |")
    lines.append("|---|---|---|---|---|---|")
    for r in rows:
        b = r["hand_l1_by_skin_distance"] or {}
        tc = r["train_chamfer_training"] or {}
        hands = ", ".join(f"{v:.1f}" for k, v in tc.items() if k.startswith("cd_") and k != "cd_object")
        lines.append(f"| {r['name']} | {r['inside_recall_hand']:.2f} | {r['inside_precision_hand']:.2f} | "
                     f"{b.get('skin', float('nan')):.4f} / {b.get('near', float('nan')):.4f} / {b.get('far', float('nan')):.4f} | "
                     f"{hands} | {r['seconds']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--names", nargs="*", default=None)
    ap.add_argument("--oracle", default=None, help="a results.json with the exact-SDF (oracle) row")
    ap.add_argument("--out", default=None, help="JSON to write (with the run metadata)")
    a = ap.parse_args()
    names = a.names or [Path(r).name for r in a.runs]
    oracle = json.loads(Path(a.oracle).read_text()).get("oracle") if a.oracle else None
    rows = [_row(Path(r), n, oracle) for r, n in zip(a.runs, names, strict=True)]
    md = markdown(rows, oracle)
    print(md)
    if a.out:
        from meta import run_meta

        Path(a.out).write_text(json.dumps({**run_meta(), "oracle": oracle, "runs": rows, "markdown": md}, indent=2,
                                          default=float))


if __name__ == "__main__":
    main()
