"""A report from smoke outputs; a checkpoint that does not match the store is a clear error."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ngmodel.errors import NgModelError
from ngmodel.evaluate import ChamferConf, EvalConf, evaluate
from ngmodel.infer import InferConf, infer_latents


def _conf(run, **kw):
    return EvalConf(checkpoint=str(run), infer=InferConf(iterations=30), chamfer=ChamferConf(queries=5000, grid=24,
                    surface_points=2000, train_scenes_per_hand=1), **kw)


def test_report_from_smoke_outputs(smoke_run, tmp_path):
    r = evaluate(_conf(smoke_run, out=str(tmp_path)))
    for name in ("report.md", "index.html", "results.json", "table.csv", "table.tex", "codes_test.pt"):
        assert (tmp_path / name).exists(), name
    assert set(r["figures"]) == {"tsne", "contact_maps", "reconstructions", "reconstructions_train", "retrieval"}
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["test_scenes"] == 3 and saved["paper"]["cd_object"] == 1.33
    t = saved["test"]
    assert 0 <= t["far_gt"] <= t["near_gt"] <= 1 and t["cd_object"] > 0
    md = (tmp_path / "report.md").read_text()
    assert "| cracker_box (paper) | 1.33 |" in md and "fig/tsne.png" in md
    assert "\\begin{tabular}" in (tmp_path / "table.tex").read_text()
    c = saved["contacts"]  # decoded contacts against the nearest training grasp's and the grasp's own
    assert set(c) == set(saved["hands"]) and sum(v["scenes"] for v in c.values()) == 3
    for v in c.values():
        assert all(np.isnan(v[k]) or 0 <= v[k] <= 1 for k in ("precision_nearest", "recall_nearest", "recall_own"))
    assert "| hand | precision, nearest |" in md
    # the exact SDFs through the same protocol: a floor the model cannot beat by much
    assert "| cracker_box (exact SDF, test) |" in md
    assert 0 < saved["oracle"]["cd_object"] < t["cd_object"] + 1.0
    assert all(0 <= saved["inside_recall"][k][o] <= 1 for k in ("test", "train") for o in ("object", "hand"))
    assert "Inside samples predicted inside" in md


def test_joined_table_over_evaluations(smoke_run, tmp_path):
    from ngdata.errors import NgDataError
    from ngmodel.report import join_tables

    a = tmp_path / "a"
    evaluate(_conf(smoke_run, out=str(a), figures=False))
    b = tmp_path / "sweep" / "b"
    b.mkdir(parents=True)
    r = json.loads((a / "results.json").read_text())
    r["object"], r["paper"] = "soup_can", None
    (b / "results.json").write_text(json.dumps(r))
    md = join_tables([a, tmp_path / "sweep"], tmp_path / "joined").read_text()
    assert "| cracker_box (ours, test) |" in md and "| soup_can (ours, test) |" in md
    assert "| cracker_box (paper) | 1.33 |" in md and "soup_can (paper)" not in md
    # header; per object test, exact SDF, (paper), train; the means of test, exact SDF, paper (of 1), train
    assert (tmp_path / "joined" / "table.csv").read_text().count("\n") == 1 + 4 + 3 + 4
    assert "| mean of 2 (ours, test) |" in md and "| mean of 1 (paper) | 1.33 |" in md
    ours, exact = r["test"], r["oracle"]
    line = next(x for x in md.splitlines() if x.startswith("| soup_can | ") and "x" in x)  # the targets table
    ratio = ours["cd_object"] / exact["cd_object"]
    assert (f"| {ratio:.2f}x |" in line) == (ratio <= 1.5), line  # a miss is bold, with its excess
    assert "cells meet their target" in md and "K = 10" in md and "### Decoded contacts" in md
    from tests.conftest import run_json, run_script

    doc, _ = run_json("ngmodel", "table", str(a), str(tmp_path / "sweep"), f"out={tmp_path / 'j3'}", "--json")
    assert len(doc["table1"]) == 11 and doc["table1"][0]["row"].startswith("cracker_box")
    proc = run_script("ngmodel", "table", str(tmp_path / "nowhere"), f"out={tmp_path / 'j4'}", "--json")
    assert proc.returncode == 2 and proc.stdout == "" and "nowhere" in proc.stderr
    (tmp_path / "empty").mkdir()
    with pytest.raises(NgDataError, match="empty: no evaluation results.json"):
        join_tables([tmp_path / "empty"], tmp_path / "j2")


def test_inference_lowers_the_sdf_loss(smoke_run, tiny_store):
    from ngmodel.data import load_scenes
    from ngmodel.evaluate import load_model

    module = load_model(smoke_run / "checkpoints" / "final.ckpt")
    test = load_scenes(tiny_store, "cracker_box", "test")
    _, rec = infer_latents(module, test.xyz, test.sdf, InferConf(iterations=60, samples=1000))
    h = rec["history"]
    assert h[-1]["sdf_object"] + h[-1]["sdf_hand"] < h[0]["sdf_object"] + h[0]["sdf_hand"]


def test_a_checkpoint_of_another_store_is_refused(smoke_run, tmp_path, tiny_store):
    import shutil

    import zarr

    other = tmp_path / "other.zarr"
    shutil.copytree(tiny_store, other)
    root = zarr.open_group(str(other), mode="r+", use_consolidated=False)
    root.attrs["build_key"] = "0123456789abcdef"
    zarr.consolidate_metadata(str(other))
    with pytest.raises(NgModelError, match="another dataset"):
        evaluate(_conf(smoke_run, dataset=str(other), out=str(tmp_path / "e")))
    ck = torch.load(smoke_run / "checkpoints" / "final.ckpt", weights_only=False)
    ck["hyper_parameters"]["object"] = "soup_can"
    torch.save(ck, tmp_path / "bad.ckpt")
    with pytest.raises(NgModelError, match="trained on object 'soup_can'"):
        evaluate(_conf(tmp_path / "bad.ckpt", out=str(tmp_path / "e2")))
    with pytest.raises(NgModelError, match="not a checkpoint: no such file"):
        evaluate(_conf(tmp_path / "missing"))


def test_non_finite_weights_and_truncated_checkpoints_are_refused_at_load(smoke_run, tmp_path):
    from ngmodel.evaluate import load_model, zero_level_meshes

    final = smoke_run / "checkpoints" / "final.ckpt"
    ck = torch.load(final, weights_only=False)
    name = next(k for k, v in ck["state_dict"].items() if v.is_floating_point() and v.numel() > 1)
    ck["state_dict"][name] = torch.full_like(ck["state_dict"][name], float("nan"))
    torch.save(ck, tmp_path / "nan.ckpt")
    with pytest.raises(NgModelError, match=rf"checkpoint=.*nan.ckpt: not a usable checkpoint: {name} holds .* "
                                           r"non-finite"):
        load_model(tmp_path / "nan.ckpt")
    (tmp_path / "cut.ckpt").write_bytes(final.read_bytes()[:20000])
    with pytest.raises(NgModelError, match=r"checkpoint=.*cut.ckpt: not a checkpoint.*: truncated or damaged \(not a complete zip archive\)"):
        load_model(tmp_path / "cut.ckpt")
    module = load_model(final)
    z = torch.full_like(module.codes.weight[0].detach(), float("nan"))  # a field without a zero level
    with pytest.raises(NgModelError, match="object SDF has non-finite values"):
        zero_level_meshes(module, z, 8)


def test_train_init_starts_from_the_training_code_that_explains_the_samples(smoke_run):
    """Samples decoded from training code k are fitted exactly by code k: init=train must pick it."""
    from ngmodel.evaluate import load_model
    from ngmodel.infer import best_training_codes

    module = load_model(smoke_run / "checkpoints" / "final.ckpt")
    codes = module.codes.weight.detach()
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(3, 400, 3, generator=g) * 2 - 1
    ks = [0, len(codes) // 2, len(codes) - 1]
    with torch.no_grad():
        sdf = torch.stack([module(codes[k][None], xyz[i][None])[0] for i, k in enumerate(ks)])
    sdf[0, :50, 1] = float("nan")  # unknown targets are ignored, not counted as errors
    z0 = best_training_codes(module, xyz, sdf, samples=300, generator=g, bf16=False)
    for i, k in enumerate(ks):
        assert torch.equal(z0[i], codes[k])
    z, rec = infer_latents(module, xyz, sdf, InferConf(iterations=5, init="train", bf16=False, lr=1e-4))
    assert (z - codes[ks]).abs().max() < 0.05  # the optimisation starts there and stays close
    with pytest.raises(ValueError, match="infer.init='nearest'"):
        infer_latents(module, xyz, sdf, InferConf(iterations=1, init="nearest"))


def test_joined_table_pools_the_downstream_results_by_trials(tmp_path):
    from ngmodel.report import join_tables

    def folder(name, trials, base, contact, n, sim, oracle, execution):
        f = tmp_path / name
        f.mkdir()
        (f / "results.json").write_text(json.dumps({"object": name}))  # not an evaluation: no Table 1 rows
        stats = {"rotation_deg_median": 5.0, "translation_mm_median": 4.0, "adds_mm_median": 3.0}
        (f / "pose.json").write_text(json.dumps({"object": name, "config": {"estimator": "tabletop"}, "summary": {
            "trials": trials, "success_baseline": base, "success_contact": contact, "success_true_pose": 1.0,
            "baseline": stats, "contact": stats}}))
        cell = {"similarity": sim, "oracle_similarity": oracle, "n": n, "ratio_to_oracle": sim / oracle,
                "execution_success": execution}
        (f / "transfer.json").write_text(json.dumps({"object": name, "headline": cell,
                                                     "matrix": {"human->fetch": cell, "fetch->fetch": dict(cell, n=n, execution_success=1.0)}}))

    folder("box", trials=10, base=0.5, contact=1.0, n=4, sim=0.6, oracle=0.8, execution=0.5)
    folder("can", trials=30, base=0.9, contact=0.8, n=6, sim=0.9, oracle=0.9, execution=1.0)
    md = join_tables([tmp_path], tmp_path / "joined").read_text()
    # trial-weighted: baseline (10 x 0.5 + 30 x 0.9) / 40 = 0.80, contact (10 + 24) / 40 = 0.85
    assert "| all 2 objects | tabletop | 40 | 0.80 | 0.85 | 1.00 |" in md
    # the box also with the paper's search, in pose_grid/ (an older file: no estimator recorded = grid)
    grid = {"object": "box", "summary": {"trials": 20, "success_baseline": 0.2, "success_contact": 0.4,
                                         "success_true_pose": 1.0}}
    (tmp_path / "box" / "pose_grid").mkdir()
    (tmp_path / "box" / "pose_grid" / "pose.json").write_text(json.dumps(grid))
    # the can's pose.json written before the default changed, and its pose_grid/ run: one grid row
    (tmp_path / "can" / "pose.json").write_text(json.dumps(dict(grid, object="can")))
    (tmp_path / "can" / "pose_grid").mkdir()
    (tmp_path / "can" / "pose_grid" / "pose.json").write_text(json.dumps(
        {"object": "can", "config": {"estimator": "grid"}, "summary": dict(grid["summary"], trials=30)}))
    md = join_tables([tmp_path], tmp_path / "joined").read_text()
    assert "| 1 object | tabletop | 10 | 0.50 | 1.00 | 1.00 |" in md
    # each estimator pooled on its own, the default first; the can's second grid result counted once
    assert "| all 2 objects | grid | 40 | 0.20 | 0.40 | 1.00 |" in md
    assert md.index("| box | tabletop |") < md.index("| box | grid |") and md.count("| can | grid |") == 1
    # transfer pooled by grasps: similarity (4 x 0.6 + 6 x 0.9) / 10 = 0.78; execution (2 + 6) / 10 = 0.80;
    # all pairs: box (2 + 4) / 8, can 12 / 12 -> 18 / 20 = 0.90
    assert "| all 2 objects | 10 | 0.78 |" in md and "| 0.80 | 0.90 |\n" in md
    # the matrix pooled cell by cell, weighted by grasps: human -> fetch as the headline above; fetch -> fetch
    # executed (4 + 6) / 10; human -> human in no file
    matrix = md[md.index("## Transfer matrix over all objects"):]
    assert "| human | - | 0.78 / 0.86 / 0.80 |" in matrix and "| fetch | - | 0.78 / 0.86 / 1.00 |" in matrix
    saved = json.loads((tmp_path / "joined" / "downstream.json").read_text())
    cell = saved["transfer_matrix"]["matrix"]["human->fetch"]
    assert cell["n"] == 10 and cell["ratio_to_oracle"] == pytest.approx(0.78 / 0.86)
    assert "human & - & 0.78 / 0.80" in (tmp_path / "joined" / "transfer.tex").read_text()
    assert [(r["object"], r["estimator"]) for r in saved["pose"]] == [("box", "tabletop"), ("box", "grid"),
                                                                       ("can", "grid")]
    tex = (tmp_path / "joined" / "table2.tex").read_text()
    assert "all & tabletop & 10 & 0.50 & 1.00 & 1.00" in tex and "all & grid & 40 & 0.20 & 0.40 & 1.00" in tex


def test_two_evaluations_of_one_object_are_told_apart():
    from ngmodel.report import evaluation_labels

    folders = [Path("runs/cpu/box/eval"), Path("runs/cpu/box/eval_big"), Path("runs/cpu_fp32/box/eval"),
               Path("runs/cpu/can/eval")]
    assert evaluation_labels(folders, ["box", "box", "box", "can"]) == [
        "box [cpu/box/eval]", "box [eval_big]", "box [cpu_fp32/box/eval]", "can"]
    # two evaluations pooled: the pooled row says so
    from ngmodel.report import _all_objects

    assert _all_objects([{"object": "box", "label": "box [a]"}, {"object": "box", "label": "box [b]"},
                         {"object": "can", "label": "can"}]) == "all 3 evaluations (2 objects)"
    assert _all_objects([{"object": "box"}, {"object": "can"}]) == "all 2 objects"


def test_inside_recalls_find_a_hand_output_that_never_turns_negative():
    from ngmodel.evaluate import inside_recalls

    class SphereNoHand(torch.nn.Module):  # object: the sphere of radius 0.5; hand: +0.001 everywhere
        def forward(self, z, x):
            return torch.stack([x.norm(dim=-1) - 0.5, torch.full(x.shape[:-1], 1e-3)], dim=-1)

    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(3, 500, 3, generator=g) * 2 - 1
    sdf = torch.stack([xyz.norm(dim=-1) - 0.5, torch.rand(3, 500, generator=g) * 0.02 - 0.01], dim=-1)
    r = inside_recalls(SphereNoHand(), torch.zeros(3, 4), xyz, sdf, samples=200, bf16=False)
    assert r == {"object": 1.0, "hand": 0.0}


def test_report_of_zero_inference_iterations_has_no_final_loss():
    # `infer.iterations=0` evaluates the starting codes; the report once failed on the missing loss
    from ngmodel.report import _inference_line

    assert "no final loss" in _inference_line({"scenes": 25, "iterations": 0, "seconds": 1.0})
    line = _inference_line({"scenes": 25, "iterations": 800, "seconds": 1.0, "sdf_object": 0.004, "sdf_hand": 0.0062})
    assert line.endswith("final clamped L1 object 0.0040, hand 0.0062.")


def test_reference_fields_and_the_threshold():
    """The exact SDF is a reference, not a floor: a field negative only in a thin shell under the
    surface scores lower; the script's threshold 1e-4 admits queries the strict test leaves out."""
    from ngmodel.evaluate import inside_chamfers, uniform_ball

    q = uniform_ball(200_000, 0)
    g = np.random.default_rng(1).normal(size=(4000, 3))
    surface = 0.5 * g / np.linalg.norm(g, axis=1, keepdims=True)  # a sphere of radius 0.5
    exact = np.linalg.norm(q, axis=1) - 0.5
    shell = np.where(exact > -0.02, exact, 1.0)
    no_hand = np.ones(len(q))
    cd_exact = inside_chamfers(q, exact, no_hand, surface, surface)["cd_object"]
    cd_shell = inside_chamfers(q, shell, no_hand, surface, surface)["cd_object"]
    assert cd_shell < 0.5 * cd_exact
    near = np.full(len(q), 5e-5)
    assert np.isfinite(inside_chamfers(q, near, no_hand, surface, surface, threshold=1e-4)["cd_object"])
    assert inside_chamfers(q, near, no_hand, surface, surface, threshold=0.0)["cd_object"] == float("inf")


def test_rescoring_saved_codes_and_the_paper_defaults(smoke_run, tmp_path):
    """codes= reuses an evaluation's inferred codes (and records their settings); other scenes' codes
    are refused. The defaults are the paper's protocol."""
    import dataclasses

    assert (InferConf().init, InferConf().iterations, InferConf().lr, InferConf().samples,
            InferConf().decay_at) == ("random", 800, 5e-3, 8000, 0.5)
    assert (ChamferConf().queries, ChamferConf().threshold) == (1_000_000, 1e-4)
    a = evaluate(_conf(smoke_run, out=str(tmp_path / "a"), figures=False))
    conf = _conf(smoke_run, out=str(tmp_path / "b"), figures=False, codes=str(tmp_path / "a"))
    conf.infer = dataclasses.replace(conf.infer, iterations=1)  # overridden by the saved settings
    b = evaluate(conf)
    assert b["retrieval"]["all"] == a["retrieval"]["all"] and b["config"]["infer"]["iterations"] == 30
    assert a["normalisation"]["rule"] == "object"
    saved = torch.load(tmp_path / "a" / "codes_test.pt", weights_only=False)
    saved["labels"] = saved["labels"][:-1]
    torch.save(saved, tmp_path / "short.pt")
    with pytest.raises(NgModelError, match="not this split's"):
        evaluate(_conf(smoke_run, out=str(tmp_path / "c"), figures=False, codes=str(tmp_path / "short.pt")))


def test_joined_contacts_and_targets_pool_what_is_defined():
    """A hand with nothing decoded on one object (precision NaN) pools the precision over the others;
    a target is met up to its bound and missed beyond it, by the excess shown."""
    from ngmodel.report import contacts_markdown, targets_markdown

    def ev(prec, cd_hand):
        c = {"precision_nearest": prec, "recall_nearest": 0.5, "precision_own": prec, "recall_own": 0.5, "scenes": 2}
        row = {"cd_object": 1.5, **{f"cd_{h}": cd_hand for h in ("fetch", "panda", "barrett", "allegro", "human")},
               "near_z": 0.76, "near_gt": 0.8}
        return {"contacts": {"fetch": c}, "test": row, "oracle": {k: 1.0 for k in row if k.startswith("cd_")},
                "config": {"contact_m": 0.005, "contact_radius_m": 0.01}}

    md = contacts_markdown([("a", ev(float("nan"), 2.0)), ("b", ev(0.6, 3.0))])
    assert "| fetch | 0.60 | 0.50 | 0.60 | 0.50 | 4 |" in md
    md = targets_markdown([("a", ev(0.6, 2.0)), ("b", ev(0.6, 3.0))])
    assert "| a | 1.50x | 2.00x | 2.00x | 2.00x | 2.00x | 2.00x | 0.95 |" in md  # every bound is met
    assert "| b | 1.50x | **3.00x (+1.00)** |" in md and "9 of 14 cells meet their target" in md  # b misses its five hands


def test_the_reach_figures_name_the_twins_that_leave_no_grasp():
    from ngmodel.report import _reach_figures

    def t(grasp, rot, adds, ok):
        return {"grasp": grasp, "baseline": {"rotation_deg": rot, "adds_mm": adds}, "success_baseline": ok,
                "success_contact": ok}

    f = _reach_figures([t(None, 179.0, 2.0, False), t(None, 177.0, 4.0, False), t(3, 1.0, 1.0, True),
                        t(4, 2.0, 1.5, False)])
    assert (f["no_grasp"], f["no_grasp_rotation_deg_median"], f["no_grasp_adds_mm_median"]) == (2, 178.0, 3.0)
    assert (f["held_baseline_with_grasp"], f["with_grasp"]) == (1, 2)
    assert _reach_figures([]) == {}  # a summary without its trials: no row
