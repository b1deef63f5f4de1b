"""bench/gpu.py, the script for a GPU lease, runs end to end on the CPU with a small decoder, and its
checkpoint is one that ``ngmodel eval`` evaluates against the exported store."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.conftest import run_script

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "gpu.py"


def _py(*args, cwd):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_gpu_bench_runs_on_cpu_and_its_checkpoint_evaluates(tiny_store, tmp_path):
    table = tmp_path / "t.pt"
    r = _py("export", "--store", tiny_store, "--object", "cracker_box", "--out", str(table), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    out = tmp_path / "out"
    r = _py("run", "--device", "cpu", "--table", str(table), "--out-dir", str(out), "--layers", "2", "--width", "32",
            "--samples", "256", "--scenes", "4", "--steps", "2", "--epochs", "2", "--train-seconds", "60",
            "--no-compile", "--git-revision", "test", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((out / "gpu.json").read_text())
    assert doc["git_revision"] == "test" and doc["device"] == "cpu"
    assert [s["variant"] for s in doc["steps"]] == ["fp32"] and doc["steps"][0]["points_per_second"] > 0
    assert doc["projection"]["steps"] == 2000 * 16  # the paper's epochs x ceil(250 / 16)
    assert doc["training"]["epochs_done"] == 2 and doc["training"]["scenes"] == 9
    ckpt = out / doc["training"]["checkpoint"]
    assert "optimizer_states" not in torch.load(ckpt, weights_only=False)  # weights only: small to bring back
    r = run_script("ngmodel", "eval", f"checkpoint={ckpt}", f"dataset={tiny_store}", f"out={tmp_path / 'eval'}",
                   "infer.iterations=3", "infer.samples=128", "chamfer.queries=2000", "chamfer.grid=16",
                   "chamfer.oracle=false", "figures=false", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((tmp_path / "eval" / "results.json").read_text())["train_scenes"] == 9


def test_gpu_bench_without_a_gpu_says_so():
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    r = subprocess.run([sys.executable, str(SCRIPT), "run"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip() == "bench/gpu.py: error: --device cuda: no CUDA GPU here (use --device cpu to check the script)"
