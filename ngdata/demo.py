"""``ngdata demo``: facts and pictures of every object and hand, and a few grasps per hand.

Later stages (dataset, training, evaluation) extend this job.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from tqdm import tqdm

from ngdata.facts import hand_facts
from ngdata.hands import load_hand
from ngdata.objects import load_object
from ngdata.render import PALETTE, hand_scene, render_views, save_png

log = logging.getLogger(__name__)


def run_demo(out: str | Path, objects: list[str], hands: list[str], image_size: int = 256,
             grasp_object: str = "cracker_box", grasp_n: int = 8, grasp_max_candidates: int = 1024) -> dict:
    """Write ``objects/<name>.{json,png}``, ``hands/<name>.json`` and ``hands/<name>_<q>.png``,
    ``grasps/<hand>/`` (a small ``ngdata sample`` run per hand on ``grasp_object``), plus
    ``index.md`` and ``index.html`` that show them. Returns the summary."""
    out = Path(out)
    (out / "objects").mkdir(parents=True, exist_ok=True)
    (out / "hands").mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    summary = {"objects": {}, "hands": {}}
    for name in tqdm(objects, desc="objects", unit="obj"):
        obj = load_object(name)
        facts = obj.facts()
        (out / "objects" / f"{obj.name}.json").write_text(json.dumps(facts, indent=2))
        save_png(render_views([(obj.mesh, PALETTE["object"])], size=image_size, title=f"{obj.name} ({obj.source})"),
                 out / "objects" / f"{obj.name}.png")
        summary["objects"][obj.name] = facts
    for name in tqdm(hands, desc="hands", unit="hand"):
        hand = load_hand(name)
        facts = hand_facts(name, "open")
        (out / "hands" / f"{name}.json").write_text(json.dumps(facts, indent=2))
        for preset in ("open", "mid", "closed"):
            q = hand.preset(preset)
            save_png(render_views(hand_scene(hand, q), size=image_size, title=f"{name}: q={preset}"),
                     out / "hands" / f"{name}_{preset}.png")
        summary["hands"][name] = facts
    summary["grasps"] = {}
    if grasp_n > 0:
        from ngdata.errors import NgDataError
        from ngdata.physics import PhysicsSettings
        from ngdata.sample_app import run_sample
        from ngdata.sampler import SamplerSettings

        settings = SamplerSettings(max_candidates=grasp_max_candidates, accept_factor=2.0)
        for name in tqdm(hands, desc=f"grasps on {grasp_object}", unit="hand"):
            try:
                s = run_sample(grasp_object, name, grasp_n, 0, out / "grasps" / name, settings, PhysicsSettings(),
                               show_progress=False)
            except NgDataError as exc:
                log.warning("demo: %s", exc)
                continue
            summary["grasps"][name] = {k: s[k] for k in ("candidates", "accepted", "selected", "epsilon_median",
                                                         "sim_success_rate", "seconds")}
    summary["seconds"] = round(time.time() - t0, 2)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    _write_index(out, summary)
    return summary


def _write_index(out: Path, summary: dict) -> None:
    lines = ["# NeuralGrasps demo: objects and hands", "",
             "## Objects (watertight, canonical frame, metres)", "",
             "| object | extents (m) | volume (cm^3) | input watertight | repair | deviation max (m) |",
             "|---|---|---|---|---|---|"]
    for n, f in summary["objects"].items():
        ext = " x ".join(f"{x:.3f}" for x in f["extents_m"])
        lines.append(f"| {n} | {ext} | {f['volume_m3'] * 1e6:.1f} | {f['watertight_input']} | "
                     f"{f['repair_method']} | {f['deviation_m']['max_m']:.2e} |")
    lines += ["", "## Hands", "", "| hand | DoF | links | source | licence |", "|---|---|---|---|---|"]
    for n, f in summary["hands"].items():
        lines.append(f"| {n} | {f['dof']} | {len(f['links'])} | {f['source']['package']} "
                     f"{f['source']['version']} | {f['license']} |")
    if summary.get("grasps"):
        lines += ["", "## Grasps (`ngdata sample`, seed 0)", "",
                  "| hand | candidates | accepted | selected | epsilon median | held in physics | seconds |",
                  "|---|---|---|---|---|---|---|"]
        for n, g in summary["grasps"].items():
            lines.append(f"| {n} | {g['candidates']} | {g['accepted']} | {g['selected']} | {g['epsilon_median']:.4f} | "
                         f"{100 * (g['sim_success_rate'] or 0):.0f} % | {g['seconds']:.0f} |")
    lines += ["", "## Pictures", ""]
    lines += [f"![{n}](objects/{n}.png)" for n in summary["objects"]]
    lines += [f"![{n} {p}](hands/{n}_{p}.png)" for n in summary["hands"] for p in ("open", "mid", "closed")]
    lines += [f"![grasps {n}](grasps/{n}/sheet.png)" for n in summary.get("grasps", {})]
    (out / "index.md").write_text("\n".join(lines) + "\n")
    imgs = "".join(f'<figure><img src="{p}"><figcaption>{p}</figcaption></figure>'
                   for p in [f"objects/{n}.png" for n in summary["objects"]]
                   + [f"hands/{n}_{q}.png" for n in summary["hands"] for q in ("open", "mid", "closed")]
                   + [f"grasps/{n}/sheet.png" for n in summary.get("grasps", {})])
    html = ("<!doctype html><meta charset='utf-8'><title>NeuralGrasps demo</title>"
            "<style>body{font-family:sans-serif;margin:2em}img{max-width:100%}table{border-collapse:collapse}"
            "td,th{border:1px solid #ccc;padding:4px 8px}</style>"
            f"<h1>NeuralGrasps demo</h1>{_md_tables_to_html(lines)}{imgs}")
    (out / "index.html").write_text(html)


def _md_tables_to_html(lines: list[str]) -> str:
    html, in_table = [], False
    for line in lines:
        if line.startswith("|") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            tag = "th" if not in_table else "td"
            if not in_table:
                html.append("<table>")
                in_table = True
            html.append("<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>")
        elif line.startswith("|---"):
            continue
        else:
            if in_table:
                html.append("</table>")
                in_table = False
            if line.startswith("## "):
                html.append(f"<h2>{line[3:]}</h2>")
    if in_table:
        html.append("</table>")
    return "".join(html)
