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


def blob_distances(run: Path, queries: int = 200_000) -> dict[str, dict]:
    """Where the hand output is inside: for the first training scene of each hand (its trained code),
    the uniform queries with predicted hand SDF < 1e-4, their count and their distances (mm) to the
    scene's rendered hand cloud (median, 90th percentile). A fitted hand has them within millimetres."""
    import numpy as np
    from scipy.spatial import cKDTree

    from ngmodel.data import load_scenes
    from ngmodel.diagnose import train_row_clouds
    from ngmodel.evaluate import load_model, predict_sdf, uniform_ball

    module = load_model(run / "checkpoints" / "final.ckpt")
    store, obj = module.hparams["dataset"], module.hparams["object"]
    table = load_scenes(store, obj, "train", list(module.hparams["hands"]))
    q = uniform_ball(queries, 0)
    out = {}
    for r in train_row_clouds(store, obj, table, 1):
        f = predict_sdf(module, module.codes.weight[r["scene"]].detach(), q)
        inside = q[f[:, 1] < 1e-4]
        d = cKDTree(r["hand_cloud"]).query(inside)[0] * table.scale_m * 1e3 if len(inside) else np.array([np.nan])
        out[r["hand"]] = {"inside_queries": int(len(inside)), "median_mm": float(np.median(d)),
                          "p90_mm": float(np.percentile(d, 90))}
    return out


def _row(run: Path, name: str, oracle: dict | None, blob: bool = False) -> dict:
    """One run; ``run`` may name its evaluation folder after a colon (``RUN:EVAL``, default ``RUN/eval``)."""
    run, _, eval_dir = str(run).partition(":")
    run = Path(run)
    m = json.loads((run / "metrics.json").read_text())
    ev = Path(eval_dir or run / "eval") / "results.json"
    r = json.loads(ev.read_text()) if ev.exists() else None
    out = {"name": name, "run": str(run), "store": Path(m.get("dataset", "?")).parent.name,
           "seconds": m["seconds"], "epochs": m["epochs"],
           "inside_recall_hand": m["final_inside_recall"].get("hand"),
           "inside_precision_hand": m.get("final_inside_precision", {}).get("hand"),
           "hand_l1_by_skin_distance": m.get("final_hand_l1_by_skin_distance"),
           "train_chamfer_training": m.get("train_chamfer"), "train_chamfer_queries": m.get("train_chamfer_queries")}
    if blob:
        out["blob"] = blob_distances(run)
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
    lines.append("| run | store | hand inside recall | hand inside precision | hand L1 skin / near / far | train-row CD "
                 "in training (object; hands) | seconds |")
    lines.append("|---|---|---|---|---|---|---|")
    for r in rows:
        if r["inside_precision_hand"] is None:  # a run from before the diagnostics
            continue
        b = r["hand_l1_by_skin_distance"] or {}
        tc = r["train_chamfer_training"] or {}
        hands = ", ".join(f"{v:.1f}" for k, v in tc.items() if k.startswith("cd_") and k != "cd_object")
        hands = f"{tc['cd_object']:.1f}; {hands}" if "cd_object" in tc else hands
        lines.append(f"| {r['name']} | {r['store']} | {r['inside_recall_hand']:.2f} | {r['inside_precision_hand']:.2f} | "
                     f"{b.get('skin', float('nan')):.4f} / {b.get('near', float('nan')):.4f} / {b.get('far', float('nan')):.4f} | "
                     f"{hands} | {r['seconds']:.0f} |")
    if any("blob" in r for r in rows):
        hands = list(next(r["blob"] for r in rows if "blob" in r))
        lines += ["", "| run | " + " | ".join(f"{h}: inside queries, median / p90 mm to the hand" for h in hands) + " |",
                  "|---|" + "---|" * len(hands)]
        for r in rows:
            if "blob" in r:
                b = r["blob"]
                lines.append(f"| {r['name']} | " + " | ".join(
                    f"{b[h]['inside_queries']}, {b[h]['median_mm']:.0f} / {b[h]['p90_mm']:.0f}" for h in hands) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--names", nargs="*", default=None)
    ap.add_argument("--oracle", default=None, help="a results.json with the exact-SDF (oracle) row")
    ap.add_argument("--out", default=None, help="JSON to write (with the run metadata)")
    ap.add_argument("--blob", action="store_true", help="also where the hand output is inside (blob_distances)")
    a = ap.parse_args()
    names = a.names or [Path(r.partition(":")[0]).name for r in a.runs]
    oracle = json.loads(Path(a.oracle).read_text()).get("oracle") if a.oracle else None
    rows = [_row(r, n, oracle, a.blob) for r, n in zip(a.runs, names, strict=True)]
    md = markdown(rows, oracle)
    print(md)
    if a.out:
        from meta import run_meta

        Path(a.out).write_text(json.dumps({**run_meta(), "oracle": oracle, "runs": rows, "markdown": md}, indent=2,
                                          default=float))


if __name__ == "__main__":
    main()
