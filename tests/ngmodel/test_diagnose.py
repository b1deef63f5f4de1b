"""The training diagnostics: precision, the hand L1 by distance to the skin, the train-row Chamfer."""

import json

import numpy as np
import pytest
import torch

from ngmodel.data import load_scenes
from ngmodel.diagnose import DiagnoseConf, train_row_chamfer, train_row_clouds
from ngmodel.evaluate import EvalConf, evaluate, load_model, uniform_ball
from ngmodel.losses import inside_precision, l1_by_band
from ngmodel.train import format_metrics, run_train
from tests.ngmodel.test_train import _smoke


def test_inside_precision_finds_a_blob():
    target = torch.tensor([-0.01, -0.01, 0.2, 0.3, 0.4])
    assert float(inside_precision(torch.tensor([-0.01, -0.01, 0.1, 0.1, 0.1]), target)) == 1.0
    # inside everywhere: full recall, but only 2 of the 5 predicted-inside samples are inside
    assert float(inside_precision(torch.full((5,), -0.01), target)) == pytest.approx(0.4)
    assert torch.isnan(inside_precision(torch.ones(5), target))


def test_l1_by_band_splits_the_loss_by_distance_to_the_surface():
    target = torch.tensor([0.001, -0.002, 0.01, 0.3])
    pred = torch.tensor([0.003, -0.002, 0.0, 0.3])
    bands = l1_by_band(pred, target, delta=0.05, clamp="both")
    assert float(bands["skin"]) == pytest.approx(0.001)  # (0.002 + 0) / 2
    assert float(bands["near"]) == pytest.approx(0.01)
    assert float(bands["far"]) == 0.0
    assert torch.isnan(l1_by_band(pred[:2], target[:2])["far"])  # an empty band


def test_train_row_chamfer_is_the_evaluations_train_row(smoke_run, tiny_store, tmp_path):
    """The diagnostic reproduces `ngmodel eval`'s train row (same queries, threshold, scenes)."""
    conf = EvalConf(checkpoint=str(smoke_run), out=str(tmp_path), figures=False)
    conf.infer.iterations, conf.infer.samples, conf.infer.progress = 2, 64, False
    conf.chamfer.queries, conf.chamfer.threshold, conf.chamfer.oracle = 20000, 0.05, False
    row = evaluate(conf)["train"]
    module = load_model(smoke_run / "checkpoints" / "final.ckpt")
    table = load_scenes(tiny_store, "cracker_box")
    rows = train_row_clouds(tiny_store, "cracker_box", table, conf.chamfer.train_scenes_per_hand)
    got = train_row_chamfer(module, rows, uniform_ball(20000, conf.chamfer.seed), 0.05)
    assert np.isfinite(got["cd_object"])
    for k, v in got.items():
        assert v == pytest.approx(row[k], rel=1e-5, nan_ok=True), k


def test_metrics_carry_the_diagnostics(tiny_store, tmp_path):
    m = run_train(_smoke(tiny_store, tmp_path, "diagnose.chamfer_every=1", "diagnose.threshold=0.05"))
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert [r["epoch"] for r in saved["train_chamfer_history"]] == [1, 2]
    assert set(saved["train_chamfer"]) == {"epoch", "cd_object", "cd_fetch", "cd_panda", "cd_barrett"}
    assert set(saved["final_inside_precision"]) == {"object", "hand"}
    assert set(saved["final_hand_l1_by_skin_distance"]) == {"skin", "near", "far"}
    text = format_metrics(m)
    assert "hand L1 by distance to the skin: skin" in text and "train-row Chamfer (x1e-3, trained codes, 5000" in text
    events = b"".join(p.read_bytes() for p in (tmp_path / "tb").rglob("events.out.tfevents*"))
    for tag in (b"train_chamfer/fetch", b"precision/hand", b"hand_l1/skin"):
        assert tag in events, tag
    assert run_train(_smoke(tiny_store, tmp_path / "off", "diagnose.chamfer=false"))["train_chamfer"] is None


def test_diagnose_defaults_follow_the_evaluation():
    c, e = DiagnoseConf(), EvalConf()
    assert (c.threshold, c.scenes_per_hand) == (e.chamfer.threshold, e.chamfer.train_scenes_per_hand)
