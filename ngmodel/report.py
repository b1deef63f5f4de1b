"""The evaluation report: Markdown, HTML, CSV and LaTeX tables in the layout of the paper's Table 1."""

from __future__ import annotations

import csv
import html
import logging
from pathlib import Path

log = logging.getLogger(__name__)

COLUMNS = ["cd_object", "cd_fetch", "cd_barrett", "cd_human", "cd_allegro", "cd_panda", "near_z", "near_gt",
           "far_z", "far_gt"]
HEADERS = ["CD obj", "Fetch", "Barrett", "Human", "Allegro", "Panda", "Near Z", "Near GT", "Far Z", "Far GT"]


def _fmt(v) -> str:
    if v is None:
        return "-"
    v = float(v)
    return "-" if v != v else f"{v:.2f}"


def table_rows(results: dict, label: str | None = None) -> list[tuple[str, dict]]:
    """Table 1 rows of one evaluation, named by ``label`` (default: the object's name)."""
    name = label or results["object"]
    rows = [(f"{name} (ours, test)", results["test"])]
    if results.get("oracle"):
        rows.append((f"{name} (exact SDF, test)", results["oracle"]))
    if results.get("paper"):
        rows.append((f"{name} (paper)", results["paper"]))
    rows.append((f"{name} (ours, train)", results["train"]))
    return rows


def evaluation_labels(folders: list[Path], objects: list[str]) -> list[str]:
    """Row labels of joined evaluations: the object's name; where one object has several evaluations
    (another inference budget, another experiment), also the shortest tail of each folder's path that
    tells them apart, e.g. ``cracker_box [eval_100x4096]`` or ``cracker_box [cpu/cracker_box/eval]``."""
    labels = list(objects)
    for obj in set(objects):
        idx = [i for i, o in enumerate(objects) if o == obj]
        if len(idx) < 2:
            continue
        parts = [folders[i].resolve().parts for i in idx]
        for j, (i, mine) in enumerate(zip(idx, parts, strict=True)):
            others = [p for jj, p in enumerate(parts) if jj != j]
            k = next((k for k in range(1, len(mine) + 1) if all(p[-k:] != mine[-k:] for p in others)), len(mine))
            labels[i] = f"{obj} [{'/'.join(mine[-k:])}]"
    return labels


def write_tables(out: Path, rows: list[tuple[str, dict]]) -> None:
    with open(out / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["row", *COLUMNS])
        for name, r in rows:
            w.writerow([name, *[r.get(c) for c in COLUMNS]])
    lines = [r"\begin{tabular}{l" + "r" * len(COLUMNS) + "}", r"\toprule",
             "object & " + " & ".join(HEADERS) + r" \\", r"\midrule"]
    for name, r in rows:
        lines.append(name.replace("_", r"\_") + " & " + " & ".join(_fmt(r.get(c)) for c in COLUMNS) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    (out / "table.tex").write_text("\n".join(lines) + "\n")


def _table_markdown(rows: list[tuple[str, dict]]) -> list[str]:
    """Markdown lines of a Table 1 layout: header, rule, one line per (name, row)."""
    return (["| row | " + " | ".join(HEADERS) + " |", "|---" * (len(HEADERS) + 1) + "|"]
            + [f"| {name} | " + " | ".join(_fmt(r.get(c)) for c in COLUMNS) + " |" for name, r in rows])


def _inside_lines(results: dict) -> list[str]:
    """The inside-recall sentence of the report (empty for results written before it existed)."""
    r = results.get("inside_recall")
    if not r:
        return []
    cells = "; ".join(f"{label} codes: object {r[label]['object']:.0%}, hand {r[label]['hand']:.0%}"
                      for label in ("test", "train") if label in r)
    return [f"Inside samples predicted inside (SDF < 0), {cells}. A hand at 0 % has no interior: no hand "
            "Chamfer distance is defined and the pose task's contact term has nothing to pull on.", ""]


def _contact_lines(results: dict) -> list[str]:
    """The decoded-contacts table of the report (empty for results written before it existed)."""
    c = results.get("contacts")
    if not c:
        return []
    cfg = results.get("config", {})
    lines = [f"Contacts decoded from the inferred codes (object points within {1e3 * cfg.get('contact_m', 0.005):g} mm "
             f"of the decoded hand surface) against the true contacts of the nearest training grasp (latent L1; the "
             f"grasp the pose task uses) and of the test grasp itself, matched within "
             f"{1e3 * cfg.get('contact_radius_m', 0.01):g} mm:", "",
             "| hand | precision, nearest | recall, nearest | precision, own | recall, own | scenes |",
             "|---|---|---|---|---|---|"]
    for h, r in c.items():
        lines.append(f"| {h} | {_fmt(r['precision_nearest'])} | {_fmt(r['recall_nearest'])} | {_fmt(r['precision_own'])} "
                     f"| {_fmt(r['recall_own'])} | {r['scenes']} |")
    return [*lines, ""]


def _protocol_sentence(results: dict) -> str:
    """What this evaluation's Chamfer and inference were, in one sentence (from its config)."""
    cfg = results.get("config", {})
    ch, inf = cfg.get("chamfer", {}), cfg.get("infer", {})
    norm = results.get("normalisation", {}).get("rule", "scene")
    q, thr = ch.get("queries", 100000), ch.get("threshold", 0.0)
    paper = q == 1_000_000 and thr == 1e-4 and inf.get("init") == "random" and norm == "object"
    return (f"Chamfer distances (x1e-3, normalised units, scale {results.get('scale_m', float('nan')):.3f} m, "
            f"normalisation `{norm}`): {q:,} uniform queries in the unit sphere, those with predicted SDF < {thr:g} "
            "against the rendered, fused clouds, mean squared nearest-neighbour distance each way, summed. Codes "
            f"inferred from {'a random start' if inf.get('init') == 'random' else 'the best-fitting training code'}, "
            f"{inf.get('iterations', '?')} iterations of {inf.get('samples', '?')} samples. "
            + ("This is the paper's protocol (the authors' Chamfer script)." if paper else
               "**Not the paper's protocol** in at least one of these settings (docs/training.md lists them).") + " ")


def markdown(results: dict) -> str:
    rows = table_rows(results)
    md = [f"# Evaluation: {results['object']}", "",
          f"Checkpoint `{results['checkpoint']}`, store `{results['dataset']}`: {results['test_scenes']} "
          f"{results['split']} grasps, {results['train_scenes']} training grasps, hands {', '.join(results['hands'])}.",
          "", "## Table 1 layout", "",
          _protocol_sentence(results),
          "The exact-SDF row scores the ground-truth signed distances through the same protocol: a reference, "
          "not a lower bound (interior points are measured against surface clouds, so the exact SDF pays for the "
          "object's depth; a field negative only in a thin shell under the surface scores lower). Retrieval: "
          "contact-map similarity of the training grasp nearest (Near Z) / farthest (Far Z) in latent space, and of "
          "the nearest / farthest by contact map (the oracle, GT).", "",
          *_table_markdown(rows)]
    for label, key in (("test", "test"), ("train", "train")):
        empty = {k: v for k, v in results[key].get("empty", {}).items() if v}
        if empty:
            md += ["", f"Chamfer undefined ({label}): the prediction had no inside point for "
                   + ", ".join(f"{k} in {v} scene(s)" for k, v in empty.items())
                   + "; those scenes are left out of the means above (a dash: all scenes)."]
    s = results["surface_l1_mm"]
    md += ["", "## Surface protocol (millimetres)", "",
           "Points on the marching-cubes zero level sets against the true object and posed hand surfaces: mean "
           "nearest-neighbour distance, averaged over both directions.", "",
           "| object | " + " | ".join(results["hands"]) + " |", "|---" * (len(results["hands"]) + 1) + "|",
           f"| {_fmt(s['object'])} | " + " | ".join(_fmt(s[h]) for h in results["hands"]) + " |", "",
           "## Retrieval at K", "", "| set | K | Near Z | Near GT | Far Z | Far GT |", "|---|---|---|---|---|---|"]
    for label, key in (("test vs train, all hands", "all"), ("test vs train, other hands only", "other_hands"),
                       ("train vs train (leave one out)", "train")):
        ret = results["retrieval"][key]
        for k in [k for k in ret if k != "spearman"]:
            v = ret[k]
            md.append(f"| {label} | {k} | {_fmt(v['near_z'])} | {_fmt(v['near_gt'])} | {_fmt(v['far_z'])} | "
                      f"{_fmt(v['far_gt'])} |")
    md += ["", "Per hand (test queries, K = 1):", "", "| hand | Near Z | Near GT | Far Z | Far GT |", "|---|---|---|---|---|"]
    for h, ret in results["retrieval"]["per_hand"].items():
        v = ret[1] if 1 in ret else ret["1"]
        md.append(f"| {h} | {_fmt(v['near_z'])} | {_fmt(v['near_gt'])} | {_fmt(v['far_z'])} | {_fmt(v['far_gt'])} |")
    md += ["", f"Rank correlation (Spearman) of latent vs contact-map distances, test vs train: "
               f"{results['retrieval']['all']['spearman']:.3f}.", "",
           *_gap_lines(results),
           *_inside_lines(results), *_contact_lines(results),
           _inference_line(results["inference"])]
    figs = results.get("figures", {})
    captions = {"tsne": "Latent codes (t-SNE)", "contact_maps": "Contact maps: ground truth vs predicted",
                "reconstructions": "One test grasp per hand: ground truth vs reconstruction from the inferred code",
                "reconstructions_train": "One training grasp per hand: ground truth vs reconstruction from the "
                                         "trained code",
                "retrieval": "Retrieval: query, nearest and farthest training grasp in latent space"}
    if figs:
        md += ["", "## Figures", ""]
        for k, p in figs.items():
            md += [f"### {captions.get(k, k)}", "", f"![{k}]({p})", ""]
    return "\n".join(md) + "\n"


def _gap_lines(results: dict) -> list[str]:
    g = results.get("latent_gap")
    if not g:
        return []
    return [f"Inferred codes lie a median L1 {g['query_to_bank_l1']:.2f} from their nearest training code; training "
            f"codes lie {g['bank_loo_l1']:.2f} from each other ({g['ratio']:.1f}x; median norms {g['query_norm']:.2f} "
            f"test, {g['bank_norm']:.2f} train). Well above 1x, inference lands off the training codes, where the "
            "triplet loss did not shape the latent space.", ""]


def _inference_line(inf: dict) -> str:
    """The report's inference sentence; with 0 iterations the codes are the starting codes, with no loss."""
    line = f"Latent inference: {inf['scenes']} scenes at once, {inf['iterations']} iterations, {inf['seconds']:.1f} s"
    if "sdf_object" not in inf:
        return line + " (the starting codes as they are: no optimisation, no final loss)."
    return line + f"; final clamped L1 object {inf['sdf_object']:.4f}, hand {inf['sdf_hand']:.4f}."


def find_results(paths: list[str | Path]) -> list[Path]:
    """Every evaluation ``results.json`` under ``paths`` (files or folders, searched recursively),
    sorted; a path with none is an error naming it."""
    from ngdata.errors import NgDataError

    found = []
    for p in map(Path, paths):
        hits = [p] if p.is_file() else sorted(p.rglob("results.json")) if p.is_dir() else []
        hits = [h for h in hits if h.name == "results.json"]
        if not hits:
            raise NgDataError(f"{p}: no evaluation results.json there (run `ngmodel eval` first)")
        found += hits
    return sorted(set(found))


def read_json_file(path: str | Path, what: str) -> dict:
    """A JSON object from ``path`` (``what`` says which file, e.g. "an evaluation's results.json"), or an
    :class:`NgModelError` naming the file and what is wrong (not JSON, truncated, not an object)."""
    import json

    from ngmodel.errors import NgModelError

    try:
        doc = json.loads(Path(path).read_text())
    except UnicodeDecodeError:
        raise NgModelError(f"{path}: not {what}: not text (binary or damaged)") from None
    except json.JSONDecodeError as e:
        raise NgModelError(f"{path}: not valid JSON, truncated or damaged ({e.msg} at line {e.lineno}, column "
                           f"{e.colno})") from None
    if not isinstance(doc, dict):
        raise NgModelError(f"{path}: not {what}: it holds a JSON {type(doc).__name__}, not an object")
    return doc


def check_results(doc: dict, path: Path) -> bool:
    """Whether ``doc`` (a ``results.json``) is an evaluation with Table 1 rows (True) or an evaluation
    folder's stand-in beside downstream results (False: only ``object``); anything else is refused
    naming the file and the field."""
    from ngmodel.errors import NgModelError

    if not isinstance(doc.get("object"), str) or not doc["object"]:
        raise NgModelError(f"{path}: not an evaluation results.json of `ngmodel eval`: 'object' is "
                           f"{doc.get('object')!r}, not an object's name")
    if "test" not in doc:
        if not any(any(path.parent.glob(name)) for name in (*POSE_FILES, "transfer.json")):
            raise NgModelError(f"{path}: not an evaluation results.json of `ngmodel eval`: no 'test' rows (and no "
                               "pose.json or transfer.json beside it)")
        return False
    for key in ("test", "train", "oracle", "paper"):
        value = doc.get(key)
        if key in ("test", "train") and not isinstance(value, dict):
            raise NgModelError(f"{path}: not an evaluation results.json of `ngmodel eval`: {key!r} is "
                               f"{type(value).__name__}, not the table's row (metric -> value)")
        if isinstance(value, dict):
            bad = [k for k in COLUMNS if value.get(k) is not None and not isinstance(value.get(k), int | float)]
            if bad:
                raise NgModelError(f"{path}: {key}.{bad[0]} is {value[bad[0]]!r}, not a number")
        elif value is not None:
            raise NgModelError(f"{path}: {key!r} is {type(value).__name__}, not the table's row (metric -> value)")
    return True


def join_tables(paths: list[str | Path], out: str | Path) -> Path:
    """One Table 1 over several evaluations (a multirun over objects): per object our test row, the
    exact-SDF row, the paper's row and our train row; written as ``table.md``, ``table.csv`` and ``table.tex``.
    Where the evaluation folders also hold ``pose.json`` / ``transfer.json``, ``table.md`` goes on with the
    Table 2 analog, the human -> Fetch transfer per object with pooled rows and the transfer matrix pooled
    over the objects (also ``downstream.json``, ``table2.tex``, ``transfer.tex``)."""
    import json

    found = find_results(paths)
    results = [read_json_file(f, "an evaluation's results.json") for f in found]
    evaluations = [check_results(r, Path(f)) for r, f in zip(results, found, strict=True)]
    labels = evaluation_labels([Path(f).parent for f in found], [r["object"] for r in results])
    rows, evals = [], []
    for r, label, is_eval in zip(results, labels, evaluations, strict=True):
        if not is_eval:  # a folder of downstream results (pose.json, transfer.json), no Table 1 rows
            continue
        rows += table_rows(r, label)
        evals.append((label, r))
    if len(evals) > 1:
        rows += mean_rows(evals)
    if len(set(labels)) > len(set(r.get("object") for r in results)):
        log.warning("some objects have several evaluations here; each is a row, and the pooled "
                    "downstream rows count every one of them")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_tables(out, rows)
    md = "\n".join(_table_markdown(rows)) + "\n"
    if evals:
        md += "\n" + targets_markdown(evals) + "\n" + retrieval_markdown(evals) + contacts_markdown(evals)
    pose, transfer, transfer_runs = downstream_rows(found, labels)
    pooled = pooled_transfer_matrix(transfer_runs)
    if pose or transfer:  # the evaluations also ran `ngmodel pose` / `ngmodel transfer`
        md += "\n" + downstream_markdown(pose, transfer)
        if pooled:
            md += "\n" + pooled_transfer_markdown(pooled)
            (out / "transfer.tex").write_text(transfer_latex(pooled))
        with open(out / "downstream.json", "w") as f:
            json.dump({"pose": pose, "transfer": transfer, "transfer_matrix": pooled}, f, indent=2)
    if pose:
        (out / "table2.tex").write_text(downstream_latex(pose))
    (out / "table.md").write_text(md)
    return out / "table.md"


# Table 1's targets (the hand-channel issue): a learned Chamfer within this x the exact-SDF row's, per cell
HAND_CD_TARGET = 2.0
OBJECT_CD_TARGET = 1.5
NEAR_Z_TARGET = 0.95  # Near Z at least this x Near GT
HANDS_ORDER = ("fetch", "panda", "barrett", "allegro", "human")


def _mean(values) -> float:
    v = [float(x) for x in values if x is not None and float(x) == float(x)]
    return sum(v) / len(v) if v else float("nan")


def mean_rows(evals: list[tuple[str, dict]]) -> list[tuple[str, dict]]:
    """Table 1's mean rows over the objects (each object weighs the same): ours (test), the exact SDF,
    the paper (over the objects it has), ours (train)."""
    n = len(evals)
    out = [(f"mean of {n} (ours, test)", {c: _mean(r["test"].get(c) for _, r in evals) for c in COLUMNS})]
    if all(r.get("oracle") for _, r in evals):
        out.append((f"mean of {n} (exact SDF, test)", {c: _mean(r["oracle"].get(c) for _, r in evals) for c in COLUMNS}))
    papers = [r["paper"] for _, r in evals if r.get("paper")]
    if papers:
        out.append((f"mean of {len(papers)} (paper)", {c: _mean(p.get(c) for p in papers) for c in COLUMNS}))
    out.append((f"mean of {n} (ours, train)", {c: _mean(r["train"].get(c) for _, r in evals) for c in COLUMNS}))
    return out


def _ratio_cell(ours, ref, target: float) -> tuple[str, bool | None]:
    """``ours / ref`` as ``1.3x`` (met) or ``**3.1x (+1.1x)**`` (missed by that much beyond the target)."""
    if ours is None or ref is None or not float(ref) > 0 or float(ours) != float(ours):
        return "-", None
    x = float(ours) / float(ref)
    return (f"{x:.2f}x", True) if x <= target else (f"**{x:.2f}x (+{x - target:.2f})**", False)


def targets_markdown(evals: list[tuple[str, dict]]) -> str:
    """Table 1 against its targets, per object: each learned Chamfer over the exact-SDF row's (object
    within :data:`OBJECT_CD_TARGET` x, each hand within :data:`HAND_CD_TARGET` x) and Near Z over
    Near GT (at least :data:`NEAR_Z_TARGET`); a missed cell in bold with how far beyond the target."""
    md = ["### Table 1 against its targets", "",
          f"Ours (test) over the exact-SDF row: object within {OBJECT_CD_TARGET}x, each hand within "
          f"{HAND_CD_TARGET}x; Near Z at least {NEAR_Z_TARGET} x Near GT. A miss is in bold, with how far beyond "
          "the target it is.", "",
          "| object | CD obj | " + " | ".join(h.capitalize() for h in HANDS_ORDER)
          + " | Near Z / Near GT |", "|---" * (len(HANDS_ORDER) + 3) + "|"]
    met = total = 0
    for label, r in evals:
        ref = r.get("oracle") or {}
        cells = [_ratio_cell(r["test"].get("cd_object"), ref.get("cd_object"), OBJECT_CD_TARGET)]
        cells += [_ratio_cell(r["test"].get(f"cd_{h}"), ref.get(f"cd_{h}"), HAND_CD_TARGET) for h in HANDS_ORDER]
        nz, ng = r["test"].get("near_z"), r["test"].get("near_gt")
        if nz is not None and ng:
            x = float(nz) / float(ng)
            cells.append((f"{x:.2f}" if x >= NEAR_Z_TARGET else f"**{x:.2f} (-{NEAR_Z_TARGET - x:.2f})**",
                          x >= NEAR_Z_TARGET))
        else:
            cells.append(("-", None))
        met += sum(ok is True for _, ok in cells)
        total += sum(ok is not None for _, ok in cells)
        md.append(f"| {label} | " + " | ".join(c for c, _ in cells) + " |")
    md += ["", f"{met} of {total} cells meet their target."]
    return "\n".join(md) + "\n"


def retrieval_markdown(evals: list[tuple[str, dict]]) -> str:
    """Retrieval at K = 1, 3, 5, 10 (test against train, all hands), per object and the mean."""
    ks = sorted({int(k) for _, r in evals for k in r.get("retrieval", {}).get("all", {}) if str(k).isdigit()})
    if not ks:
        return ""
    keys = ("near_z", "near_gt", "far_z", "far_gt")
    md = ["### Retrieval at K (test against train, all hands)", "",
          "Cell: Near Z / Near GT / Far Z / Far GT, each the mean contact-map similarity of the K retrieved "
          "training grasps.", "", "| object | " + " | ".join(f"K = {k}" for k in ks) + " |", "|---" * (len(ks) + 1) + "|"]

    def cell(ret: dict, k: int) -> str:
        v = ret.get(str(k)) or {}
        return " / ".join(_fmt(v.get(x)) for x in keys)

    for label, r in evals:
        md.append(f"| {label} | " + " | ".join(cell(r.get("retrieval", {}).get("all", {}), k) for k in ks) + " |")
    if len(evals) > 1:
        mean = {str(k): {x: _mean((r.get("retrieval", {}).get("all", {}).get(str(k)) or {}).get(x) for _, r in evals)
                         for x in keys} for k in ks}
        md.append(f"| mean of {len(evals)} | " + " | ".join(cell(mean, k) for k in ks) + " |")
    return "\n".join(md) + "\n"


def contacts_markdown(evals: list[tuple[str, dict]]) -> str:
    """The contacts decoded from the inferred codes against the true contacts of the nearest training
    grasp and of the test grasp itself: precision / recall per hand, pooled over the objects by scenes."""
    per_hand: dict[str, list[dict]] = {}
    for _, r in evals:
        for h, c in (r.get("contacts") or {}).items():
            if isinstance(c, dict) and c.get("scenes"):
                per_hand.setdefault(h, []).append(c)
    if not per_hand:
        return ""
    cfg = evals[0][1].get("config", {})
    md = ["", "### Decoded contacts", "",
          f"Object points within {1e3 * cfg.get('contact_m', 0.005):.0f} mm of the decoded hand surface, against the "
          f"true contacts matched within {1e3 * cfg.get('contact_radius_m', 0.01):.0f} mm; pooled over the objects "
          "by test scenes (a precision over the objects where some contact was decoded).", "",
          "| hand | precision, nearest training grasp | recall, nearest | precision, own grasp | recall, own | scenes |",
          "|---|---|---|---|---|---|"]
    for h in [h for h in HANDS_ORDER if h in per_hand] + sorted(set(per_hand) - set(HANDS_ORDER)):
        rows = per_hand[h]
        md.append(f"| {h} | " + " | ".join(_fmt(_pooled(rows, k, "scenes")) for k in
                                           ("precision_nearest", "recall_nearest", "precision_own", "recall_own"))
                  + f" | {sum(r['scenes'] for r in rows)} |")
    return "\n".join(md) + "\n"


def write_report(out: Path, results: dict) -> Path:
    out = Path(out)
    write_tables(out, table_rows(results))
    md = markdown(results)
    (out / "report.md").write_text(md)
    refresh_index(out)  # keeps the downstream sections (transfer, pose) of an earlier run
    return out / "report.md"


def to_html(md: str, title: str) -> str:
    """A small Markdown-to-HTML for the report's own subset (headings, tables, images, paragraphs)."""
    body, table = [], []

    def flush():
        if table:
            rows = [r for r in table if not set(r.replace("|", "").strip()) <= {"-"}]
            cells = [[html.escape(c.strip()) for c in r.strip().strip("|").split("|")] for r in rows]
            body.append("<table><tr>" + "".join(f"<th>{c}</th>" for c in cells[0]) + "</tr>"
                        + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in cells[1:])
                        + "</table>")
            table.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("!["):
            src = line[line.index("(") + 1:line.rindex(")")]
            body.append(f'<p><img src="{html.escape(src)}" style="max-width:100%"></p>')
        elif line.strip():
            body.append(f"<p>{html.escape(line)}</p>")
    flush()
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
             "td:first-child,th:first-child{text-align:left}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>")


def _transfer_cells(results: dict, source: str, oracle: bool) -> list[str]:
    """One row of the transfer matrix: similarity [/ oracle] [/ execution success] per target hand."""
    cells = []
    for t in results["hands"]:
        c = results["matrix"].get(f"{source}->{t}", {})
        if "similarity" not in c:  # a pair no result has
            cells.append("-")
            continue
        v = f"{c['similarity']:.2f}" + (f" / {c['oracle_similarity']:.2f}" if oracle else "")
        if "execution_success" in c:
            v += f" / {c['execution_success']:.2f}"
        cells.append(v)
    return cells


def transfer_latex(results: dict) -> str:
    hands = results["hands"]
    lines = [r"\begin{tabular}{l" + "r" * len(hands) + "}", r"\toprule",
             "source $\\rightarrow$ target & " + " & ".join(hands) + r" \\", r"\midrule"]
    lines += [s + " & " + " & ".join(_transfer_cells(results, s, oracle=False)) + r" \\" for s in hands]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def pose_latex(results: dict) -> str:
    s = results["summary"]
    return "\n".join([r"\begin{tabular}{lrrr}", r"\toprule",
                      r"object & baseline & with contact & true pose \\", r"\midrule",
                      results["object"].replace("_", r"\_") + f" & {s['success_baseline']:.3f} & "
                      f"{s['success_contact']:.3f} & {s['success_true_pose']:.3f}" + r" \\",
                      r"\bottomrule", r"\end{tabular}"]) + "\n"


def transfer_markdown(results: dict) -> str:
    hands = results["hands"]
    md = ["## Grasp transfer", "",
          f"Every test grasp ({results['test_grasps']}) as a demonstration, transferred to each hand by its nearest "
          "training grasp in latent space. Cell: contact-map similarity of the transferred grasp to the "
          "demonstration / the oracle's (best training grasp of that hand by contact map)"
          + (" / pick success of executing it." if any("execution_success" in c for c in results["matrix"].values())
             else "."), "",
          "| source \\ target | " + " | ".join(hands) + " |", "|---" * (len(hands) + 1) + "|"]
    for s in hands:
        md.append(f"| {s} | " + " | ".join(_transfer_cells(results, s, oracle=True)) + " |")
    h = results.get("headline")
    if h:
        md += ["", f"Headline, human -> Fetch: similarity {h['similarity']:.3f} = {h['ratio_to_oracle']:.2f} x the "
               f"oracle's {h['oracle_similarity']:.3f}"
               + (f"; execution success {h['execution_success']:.2f}." if "execution_success" in h else ".")]
    if results.get("figure"):
        md += ["", "![transfer](fig/transfer.png)"]
    return "\n".join(md) + "\n"


def pose_markdown(results: dict) -> str:
    s = results["summary"]
    md = ["## 6D pose with grasp contact and the pick test", "",
          f"{s['trials']} seeded table-top poses of {results['object']}, one noisy single-view cloud each "
          f"(estimator `{results.get('config', {}).get('estimator', 'grid')}`); the Fetch "
          f"training grasp nearest to the gripper is executed through each estimate; the true-pose column applies the same rule with a perfect pose.", "",
          "| | baseline | with contact | true pose |", "|---|---|---|---|",
          f"| pick success | {s['success_baseline']:.3f} | {s['success_contact']:.3f} | {s['success_true_pose']:.3f} |",
          f"| pick success, trials with a reachable grasp | {_fmt(s.get('success_baseline_reachable'))} | "
          f"{_fmt(s.get('success_contact_reachable'))} | {_fmt(s.get('success_true_pose_reachable'))} |"]
    if "baseline" in s:
        for m, label in (("rotation_deg_median", "rotation error, median (deg)"),
                         ("translation_mm_median", "translation error, median (mm)"),
                         ("adds_mm_median", "ADD-S, median (mm)"), ("adds_below_10mm", "ADD-S < 10 mm"),
                         ("adds_below_20mm", "ADD-S < 20 mm"),
                         ("region_add_mm_median", "error at the grasp's contacts, median (mm)"),
                         ("region_adds_mm_median", "contacts to the true surface, median (mm)")):
            c = s.get("contact", {}).get(m)
            md.append(f"| {label} | {_fmt(s['baseline'].get(m))} | {_fmt(c)} | |")
    if s.get("mcnemar"):
        mc = s["mcnemar"]
        md += ["", f"Paired (the same scenes): {mc['contact_only']} trials succeed with contact only, "
               f"{mc['baseline_only']} with the baseline only; McNemar's exact test p = {mc['p_value']:.3g}."]
    md += ["", f"Paper (real Fetch, 7 objects x 5 trials): baseline 0.628, with contact 0.857. "
           f"Trials with a reachable grasp: {s['with_grasp']} of {s['trials']}"
           + (f" ({s['twin_used']} through a symmetric twin of the best estimate, the best leaving none)"
              if s.get("twin_used") else "")
           + (f" ({s['fallback_used']} through a twin beyond the objective's tolerance, no closer one leaving any)"
              if s.get("fallback_used") else "")
           + f"; {s['seconds_per_trial']:.1f} s of pose estimation per trial."]
    md += _cause_lines(s.get("failure_causes"))
    if results.get("figure"):
        md += ["", "![pose](fig/pose.png)"]
    return "\n".join(md) + "\n"


def _reach_figures(trials: list[dict]) -> dict:
    """Per pose run: the trials whose baseline left no reachable grasp, with the median rotation error
    and ADD-S of their baseline (a half-turn twin reads ~180 degrees at a small ADD-S), and the picks
    held among the trials that had a grasp."""
    import numpy as np

    if not trials:  # a summary without its trials: nothing to say
        return {}
    none = [t for t in trials if t.get("grasp") is None and "baseline" in t]
    some = [t for t in trials if t.get("grasp") is not None]
    return {"no_grasp": len(none),
            "no_grasp_rotation_deg_median": float(np.median([t["baseline"]["rotation_deg"] for t in none])) if none else None,
            "no_grasp_adds_mm_median": float(np.median([t["baseline"]["adds_mm"] for t in none])) if none else None,
            "with_grasp": len(some), "held_baseline_with_grasp": sum(bool(t.get("success_baseline")) for t in some),
            "held_contact_with_grasp": sum(bool(t.get("success_contact")) for t in some)}


def _reach_lines(pose: list[dict]) -> list[str]:
    """Markdown: per (object, estimator) the trials left without a reachable grasp and how far off
    their baseline was, and the picks held where a grasp was reachable."""
    rows = [r for r in pose if r.get("no_grasp") is not None]
    if not rows:
        return []
    return (["", "Trials whose baseline left no reachable grasp (the median rotation error and ADD-S of those "
             "baselines), and picks held among the trials with a grasp:", "",
             "| object | estimator | trials | no reachable grasp | their rot. err. (deg) | their ADD-S (mm) | "
             "held, baseline | held, with contact |", "|---" * 8 + "|"]
            + [f"| {r['label']} | {r['estimator']} | {r['trials']} | {r['no_grasp']} | "
               f"{_fmt(r['no_grasp_rotation_deg_median'])} | {_fmt(r['no_grasp_adds_mm_median'])} | "
               f"{r['held_baseline_with_grasp']} / {r['with_grasp']} | {r['held_contact_with_grasp']} / {r['with_grasp']} |"
               for est, group in _by_estimator(rows) for r in group])


def _cause_table(columns: list[tuple[str, dict[str, int]]]) -> list[str]:
    """Markdown rows of failed picks by cause, one column per (header, {cause: count}), the most
    frequent cause first."""
    names = sorted({c for _, d in columns for c in d}, key=lambda c: (-sum(d.get(c, 0) for _, d in columns), c))
    return (["| cause | " + " | ".join(h for h, _ in columns) + " |", "|---" * (len(columns) + 1) + "|"]
            + [f"| {c} | " + " | ".join(str(d.get(c, 0)) for _, d in columns) + " |" for c in names])


def _pooled_cause_lines(pose: list[dict]) -> list[str]:
    """Failed picks by cause per estimator, summed over the objects: one column per (estimator, pose)."""
    groups = [(est, rows) for est, rows in _by_estimator(pose) if any(r.get("failure_causes") is not None for r in rows)]
    if not any(r.get("failure_causes") for _, rows in groups for r in rows):
        return []
    from collections import Counter

    columns = [(f"{est}, {'base' if key == 'baseline' else 'contact'}",
                sum((Counter((r.get("failure_causes") or {}).get(key) or {}) for r in rows), Counter()))
               for est, rows in groups for key in ("baseline", "contact")]
    return (["", "Failed picks by cause, all objects (ngmodel.downstream.failure_cause; columns: estimator, "
             "baseline / with contact):", ""] + _cause_table(columns))


def _cause_lines(causes: dict | None) -> list[str]:
    """Markdown table of failed picks by cause (ngmodel.downstream.failure_cause), baseline and with contact."""
    if not causes:
        return []
    return (["", "Failed picks by cause (ngmodel.downstream.failure_cause):", ""]
            + _cause_table([("baseline", causes.get("baseline", {})), ("with contact", causes.get("contact", {}))]))


def refresh_index(folder: Path) -> Path:
    """Rewrite ``index.html`` from report.md plus the downstream sections present (transfer, pose)."""
    folder = Path(folder)
    parts = [p.read_text() for p in (folder / "report.md", folder / "transfer.md", folder / "pose.md") if p.exists()]
    (folder / "index.html").write_text(to_html("\n".join(parts), "NeuralGrasps evaluation"))
    return folder / "index.html"


SUCCESS_KEYS = ("success_baseline", "success_contact", "success_true_pose")
POSE_COLUMNS = [("trials", "trials"), ("success_baseline", "baseline"), ("success_contact", "with contact"),
                ("success_true_pose", "true pose"), ("rotation_deg_median", "rot. err. (deg), base / contact"),
                ("translation_mm_median", "transl. err. (mm), base / contact"),
                ("adds_mm_median", "ADD-S (mm), base / contact"),
                ("region_adds_mm_median", "at the contacts (mm), base / contact")]


def _pooled(rows: list[dict], key: str, weight: str) -> float:
    """Weighted mean of ``key`` over rows (weights ``weight``), skipping rows where it is missing or NaN
    (e.g. a precision where nothing was decoded); NaN where no row has it."""
    pairs = [(r[key], r[weight]) for r in rows if r.get(key) is not None and r[key] == r[key] and r.get(weight)]
    w = sum(n for _, n in pairs)
    return sum(v * n for v, n in pairs) / w if w else float("nan")


POSE_FILES = ("pose.json", "pose_*/pose.json")  # beside an evaluation's results.json: `ngmodel pose` with the
# default estimator, and with others (`estimator=grid out=<eval>/pose_grid`, ...: the Makefile's paper-tables)


def downstream_rows(results_files: list[Path], labels: list[str] | None = None
                    ) -> tuple[list[dict], list[dict], list[dict]]:
    """Per-object rows of the Table 2 analog (from the ``pose.json`` files beside each evaluation's
    ``results.json``, :data:`POSE_FILES`, one row per estimator) and of the human -> Fetch transfer
    headline (from ``transfer.json``); folders without them are skipped. Each row names its
    ``object``, its ``label`` (``labels[i]``, one per file, :func:`evaluation_labels`, or else the
    object) and, for pose, its ``estimator`` (older files, which do not record it, came from the grid).
    Third, the ``transfer.json`` contents as loaded, for :func:`pooled_transfer_matrix`."""

    pose, transfer, runs = [], [], []
    for i, f in enumerate(results_files):
        folder = Path(f).parent
        for path in [q for name in POSE_FILES for q in sorted(folder.glob(name))]:
            p = read_json_file(path, "the results of `ngmodel pose`")
            s = p["summary"]
            config = p.get("config", {})
            est = config.get("estimator", "grid")
            if config.get("observation", "clean") != "clean" or config.get("object_bump_m") or config.get(
                    "object_scale_sigma"):
                est += f", {config.get('observation', 'clean')}"  # the realistic observation: its own rows
            mc = s.get("mcnemar") or {}
            row = {"object": p["object"], "label": labels[i] if labels else p["object"],
                   "estimator": est, "trials": s["trials"], **{k: s[k] for k in SUCCESS_KEYS},
                   "contact_only": mc.get("contact_only"), "baseline_only": mc.get("baseline_only"),
                   "mcnemar_p": mc.get("p_value")}
            for m in ("rotation_deg_median", "translation_mm_median", "adds_mm_median", "region_adds_mm_median"):
                row[m] = (s.get("baseline", {}).get(m), s.get("contact", {}).get(m))
            row["failure_causes"] = s.get("failure_causes")
            row.update(_reach_figures(p.get("trials") or []))
            pose.append(row)
        if (folder / "transfer.json").exists():
            t = read_json_file(folder / "transfer.json", "the results of `ngmodel transfer`")
            runs.append(t)
            h = t.get("headline")
            if h:
                cells = [c for c in t["matrix"].values() if "execution_success" in c]
                n_all = sum(c["n"] for c in cells)
                transfer.append({"object": t["object"], "label": labels[i] if labels else t["object"],
                                 "n": h["n"], "similarity": h["similarity"],
                                 "oracle_similarity": h["oracle_similarity"], "ratio_to_oracle": h["ratio_to_oracle"],
                                 "execution_success": h.get("execution_success"),
                                 "execution_all_pairs": (sum(c["execution_success"] * c["n"] for c in cells) / n_all
                                                         if n_all else None), "n_all_pairs": n_all})
    seen, unique = set(), []
    for r in pose:  # e.g. a pose.json from before the tabletop default beside a pose_grid/pose.json
        if (r["label"], r["estimator"]) in seen:
            log.warning("%s: a second %s pose result; counted once (the first, eval/pose.json)", r["label"],
                        r["estimator"])
            continue
        seen.add((r["label"], r["estimator"]))
        unique.append(r)
    unique.sort(key=lambda r: r["estimator"] != "tabletop")  # the default estimator's rows first (stable)
    return unique, transfer, runs


def pooled_transfer_matrix(runs: list[dict]) -> dict | None:
    """The 5 x 5 transfer matrix pooled over ``transfer.json`` results (``runs``): per (source,
    target) cell the similarity, the oracle's and the execution success, each weighted by the cell's
    test grasps ``n``, and ``ratio_to_oracle`` of the pooled means. Hands are those of the first
    file, in its order; a cell missing from a file is left out of that cell's pool. None without any
    transfer result."""
    if not runs:
        return None
    hands = list(runs[0].get("hands") or dict.fromkeys(h for k in runs[0]["matrix"] for h in k.split("->")))
    matrix = {}
    for s in hands:
        for t in hands:
            cells = [r["matrix"][f"{s}->{t}"] for r in runs if f"{s}->{t}" in r.get("matrix", {})]
            cell = {"n": sum(c["n"] for c in cells)}
            for k in ("similarity", "oracle_similarity", "execution_success"):
                if any(k in c for c in cells):
                    cell[k] = _pooled(cells, k, "n")
            if cell.get("oracle_similarity"):
                cell["ratio_to_oracle"] = cell["similarity"] / cell["oracle_similarity"]
            matrix[f"{s}->{t}"] = cell
    return {"hands": hands, "objects": [r["object"] for r in runs], "matrix": matrix}


def _pair(v) -> str:
    return f"{_fmt(v[0])} / {_fmt(v[1])}" if isinstance(v, (tuple, list)) else _fmt(v)


def _all_objects(rows: list[dict]) -> str:
    """The pooled row's label: "all 3 objects", "1 object"; "all 3 evaluations (2 objects)" where
    an object has several."""
    n, objects = len(rows), len({r["object"] for r in rows})
    if n != objects:
        return f"all {n} evaluations ({objects} object{'s' if objects > 1 else ''})"
    return "1 object" if n == 1 else f"all {n} objects"


def downstream_markdown(pose: list[dict], transfer: list[dict]) -> str:
    """The Table 2 analog and the transfer headline per object, each with a pooled row (trial-weighted)."""
    md = []
    if pose:
        md += ["## Pose + pick test per object (the paper's Table 2 analog)", "",
               "Pick success of the Fetch grasp executed through the estimated pose; paper (real Fetch, 7 objects "
               "x 5 trials): baseline 0.628, with contact 0.857.", "",
               "Estimator `tabletop` (the default): starts at the object's resting orientations, with the table and "
               "silhouette terms; `grid`: the paper's grid search on the object term alone (docs/downstream.md).", "",
               "`paper`: the paper's method alone; `, kinect`: under the depth-sensor model with an object "
               "instance unlike the model. McNemar: the paired exact test of with contact against the baseline "
               "(trials won by contact only / by the baseline only, p).", "",
               "| object | estimator | " + " | ".join(h for _, h in POSE_COLUMNS) + " | McNemar |",
               "|---" * (len(POSE_COLUMNS) + 3) + "|"]
        for est, rows in _by_estimator(pose):
            for r in rows:
                md.append(f"| {r['label']} | {est} | {r['trials']} | "
                          + " | ".join(_pair(r[k]) for k, _ in POSE_COLUMNS[1:]) + f" | {_mcnemar_cell(r)} |")
            pooled = [_pooled(rows, k, "trials") for k in SUCCESS_KEYS]
            md.append(f"| {_all_objects(rows)} | {est} | {sum(r['trials'] for r in rows)} | "
                      + " | ".join([*(_fmt(v) for v in pooled), *[""] * (len(POSE_COLUMNS) - 4),
                                    _mcnemar_cell(_pooled_mcnemar(rows))]) + " |")
        md += _pooled_cause_lines(pose) + _reach_lines(pose)
    if transfer:
        md += ["", "## Human -> Fetch transfer per object", "",
               "Top-1 contact-map similarity of the transferred grasp, the oracle's, their ratio, and execution "
               "success of the transferred grasp (and over all 25 hand pairs).", "",
               "| object | grasps | similarity | oracle | ratio | execution | execution, all pairs |",
               "|---|---|---|---|---|---|---|"]
        for r in transfer:
            md.append(f"| {r['label']} | {r['n']} | {_fmt(r['similarity'])} | {_fmt(r['oracle_similarity'])} | "
                      f"{_fmt(r['ratio_to_oracle'])} | {_fmt(r['execution_success'])} | {_fmt(r['execution_all_pairs'])} |")
        md.append(f"| {_all_objects(transfer)} | {sum(r['n'] for r in transfer)} | "
                  + " | ".join(_fmt(_pooled(transfer, k, "n")) for k in
                               ("similarity", "oracle_similarity", "ratio_to_oracle", "execution_success"))
                  + f" | {_fmt(_pooled(transfer, 'execution_all_pairs', 'n_all_pairs'))} |")
    return "\n".join(md) + "\n" if md else ""


def pooled_transfer_markdown(pooled: dict) -> str:
    """The pooled transfer matrix (:func:`pooled_transfer_matrix`) as a Markdown section."""
    hands, n = pooled["hands"], len(pooled["objects"])
    grasps = max(c["n"] for c in pooled["matrix"].values())
    md = ["## Transfer matrix over all objects", "",
          f"Every (source, target) pair pooled over {n} object{'s' if n > 1 else ''} (up to {grasps} test grasps "
          "per source hand), weighted by grasps. Cell: contact-map similarity of the top-1 transferred grasp / the "
          "oracle's / pick success of executing it.", "",
          "| source \\ target | " + " | ".join(hands) + " |", "|---" * (len(hands) + 1) + "|"]
    for s in hands:
        md.append(f"| {s} | " + " | ".join(_transfer_cells(pooled, s, oracle=True)) + " |")
    return "\n".join(md) + "\n"


def _pooled_mcnemar(rows: list[dict]) -> dict:
    """The exact test over the trials of several rows (their discordant counts summed)."""
    from ngmodel.metrics import mcnemar_p

    if any(r.get("contact_only") is None for r in rows):
        return {}
    b, c = sum(r["baseline_only"] for r in rows), sum(r["contact_only"] for r in rows)
    return {"contact_only": c, "baseline_only": b, "mcnemar_p": mcnemar_p(b, c)}


def _mcnemar_cell(r: dict) -> str:
    if r.get("contact_only") is None:
        return "-"
    return f"{r['contact_only']} / {r['baseline_only']}, p = {r['mcnemar_p']:.2g}"


def _by_estimator(pose: list[dict]) -> list[tuple[str, list[dict]]]:
    """The pose rows grouped by estimator, in their order of first appearance."""
    groups: dict[str, list[dict]] = {}
    for r in pose:
        groups.setdefault(r["estimator"], []).append(r)
    return list(groups.items())


def downstream_latex(pose: list[dict]) -> str:
    lines = [r"\begin{tabular}{llrrrr}", r"\toprule",
             r"object & estimator & trials & baseline & with contact & true pose \\"]
    for est, rows in _by_estimator(pose):
        lines.append(r"\midrule")
        for r in rows:
            lines.append(r["label"].replace("_", r"\_") + f" & {est} & {r['trials']} & " + " & ".join(
                _fmt(r[k]) for k in SUCCESS_KEYS) + r" \\")
        lines.append(f"all & {est} & " + str(sum(r["trials"] for r in rows)) + " & " + " & ".join(
            _fmt(_pooled(rows, k, "trials")) for k in SUCCESS_KEYS) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"
