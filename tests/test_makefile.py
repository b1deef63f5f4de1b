"""`make paper-tables`: the per-object pipeline runs its steps in order and skips finished ones."""

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")


def _dry_run(root: Path, *files: str) -> tuple[list[str], str]:
    """The steps `make -n paper-tables` would run for object `obj` with `files` (relative to root)
    already written, oldest first; and the commands' text."""
    stamp = root / "stamp"
    stamp.write_text("")
    future = time.time() + 3600
    os.utime(stamp, (future, future))  # the virtual environment counts as installed
    t0 = time.time() - 1000
    for i, f in enumerate(files):
        path = root / f
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("")
        os.utime(path, (t0 + 10 * i, t0 + 10 * i))
    out = subprocess.run(["make", "-n", "-s", "paper-tables", f"ROOT={root}", "OBJECTS=obj", "EXP=x",
                          f"STAMP={stamp}"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    steps = [line.split()[1] for line in out.splitlines() if line.startswith(".venv/bin/ng")]
    return steps, out


def test_fresh_object_runs_every_step_in_order(tmp_path):
    steps, text = _dry_run(tmp_path)
    assert steps == ["build", "train", "eval", *["pose"] * 5, "transfer", "table"]
    assert "'objects=[obj]'" in text and "resume=last" not in text
    assert "estimator=grid out=" in text  # the second pose run: the grid search, in eval/pose_grid
    assert "estimator=paper out=" in text  # the paper's method alone, clean and realistic
    assert text.count("observation=kinect object_scale_sigma=0.02 object_bump_m=0.002 rest_by_drop=true") == 2


def test_interrupted_training_resumes_and_the_build_is_kept(tmp_path):
    steps, text = _dry_run(tmp_path, "datasets/obj/build_summary.json", "train/x/obj/checkpoints/last.ckpt")
    assert steps == ["train", "eval", *["pose"] * 5, "transfer", "table"]
    assert "resume=last" in text


def test_finished_steps_are_skipped(tmp_path):
    done = ["datasets/obj/build_summary.json", "train/x/obj/checkpoints/final.ckpt",
            "train/x/obj/eval/results.json", "train/x/obj/eval/pose.json", "train/x/obj/eval/pose_grid/pose.json",
            "train/x/obj/eval/pose_paper/pose.json", "train/x/obj/eval/pose_paper_real/pose.json",
            "train/x/obj/eval/pose_real/pose.json"]
    assert _dry_run(tmp_path, *done)[0] == ["transfer", "table"]
    # a newer evaluation makes the downstream results stale
    assert _dry_run(tmp_path, *done[:2], *done[3:], done[2])[0] == [*["pose"] * 5, "transfer", "table"]
