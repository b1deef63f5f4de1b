import logging

import pytest

logging.getLogger("trimesh").setLevel(logging.ERROR)

_REPO = __import__("pathlib").Path(__file__).resolve().parents[1]
_TOOL_DIRS = {".git", ".venv", ".venv-lock", "__pycache__", ".pytest_cache", ".ruff_cache"}


def _checkout_state() -> tuple[set[str], str]:
    """Every path in the checkout (tools' own folders aside) and ``git status --porcelain``."""
    import os
    import subprocess

    paths = set()
    for root, dirs, files in os.walk(_REPO):
        dirs[:] = [d for d in dirs if d not in _TOOL_DIRS and not d.endswith(".egg-info")]
        rel = os.path.relpath(root, _REPO)
        paths.update(os.path.normpath(os.path.join(rel, n)) for n in dirs + files)
    status = subprocess.run(["git", "status", "--porcelain"], cwd=_REPO, capture_output=True, text=True).stdout
    return paths, status


@pytest.fixture(scope="session", autouse=True)
def checkout_stays_clean():
    """Tests write only to temporary folders: after the session, no new path in the checkout (ignored
    ones included, such as Hydra run folders under outputs/) and no tracked file changed."""
    import os

    if not (_REPO / ".git").exists() or os.environ.get("NG_SKIP_CLEAN_CHECK") == "1":
        yield  # not a checkout, or other jobs write into it while the tests run
        return
    before_paths, before_status = _checkout_state()
    yield
    after_paths, after_status = _checkout_state()
    new = sorted(after_paths - before_paths)
    assert not new, (f"the tests left new paths in the checkout: {new[:10]} (NG_SKIP_CLEAN_CHECK=1 skips this "
                     "check where other jobs write into the checkout while the tests run)")
    assert after_status == before_status, f"the tests changed tracked files:\n{after_status}"


@pytest.fixture(scope="session")
def all_hands():
    from ngdata.hands import HAND_NAMES, load_hand

    return {n: load_hand(n) for n in HAND_NAMES}


def tiny_plan(out, hands=("fetch", "panda", "barrett"), **kw):
    """A build plan small enough for tests: the cracker box, a few grasps per hand, few views."""
    from ngdata.build import BuildPlan

    plan = BuildPlan(out=str(out), objects=["cracker_box"], hands=list(hands), grasps_per_hand=4,
                     train_per_hand=3, test_per_hand=1, **kw)
    plan.sampler.max_candidates = 1024
    plan.render.views, plan.render.size, plan.render.cloud_points = 12, 96, 4000
    plan.sdf.num_samples = 4000
    plan.build.workers = 1
    return plan


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory):
    """A complete tiny dataset store (built once per test session); returns its path."""
    from ngdata.build import run_build

    plan = tiny_plan(tmp_path_factory.mktemp("tiny_build"))
    summary = run_build(plan, show_progress=False)
    return summary["store"]


def run_script(name: str, *args: str, cwd=None, timeout: float = 600):
    """Run an installed console script (``ngdata``, ``ngmodel``) as a user would: a subprocess from the
    environment's bin folder. Returns the CompletedProcess with text stdout and stderr."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).parent / name
    if not exe.exists():
        found = shutil.which(name)
        if found is None:
            pytest.fail(f"console script {name!r} is not installed (pip install -e .)")
        exe = Path(found)
    return subprocess.run([str(exe), *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def run_json(name: str, *args: str, cwd=None):
    """Run ``name args...`` (which must include ``--json``) and parse stdout as exactly one JSON document."""
    import json

    proc = run_script(name, *args, cwd=cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout), proc  # json.loads fails on any banner or second document


def tampered_zip(src, dst, name: str, mask: int = 1):
    """A copy of the zip ``src`` at ``dst`` with the last byte of its entry ``name`` XOR-ed with
    ``mask`` (the zip's own CRCs recomputed: only the store's manifest can tell). Returns ``dst``."""
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == name:
                data = data[:-1] + bytes([data[-1] ^ mask])
            zout.writestr(item, data)
    return dst
