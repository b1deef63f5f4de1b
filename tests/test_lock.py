"""requirements.lock: the tested set, consistent with pyproject.toml, hash-checked, and what make installs."""

import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

REPO = Path(__file__).resolve().parents[1]


def _lock() -> dict[str, tuple[Version, list[str]]]:
    """name -> (version, hashes) from requirements.lock."""
    out, name = {}, None
    for line in (REPO / "requirements.lock").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+)==(\S+)", line)
        if m:
            name = re.sub(r"[-_.]+", "-", m.group(1)).lower()
            out[name] = (Version(m.group(2)), [])
        elif name and "--hash=sha256:" in line:
            out[name][1].append(line.split("--hash=sha256:")[1].split()[0])
    return out


def test_lock_pins_every_dependency_within_its_range_with_hashes():
    lock = _lock()
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    for spec in project["dependencies"] + extras["dev"] + extras["pybullet"]:
        req = Requirement(spec)
        name = re.sub(r"[-_.]+", "-", req.name).lower()
        assert name in lock, f"{name} is in pyproject.toml but not in requirements.lock: run make lock"
        version, hashes = lock[name]
        assert req.specifier.contains(version, prereleases=True), f"{name} {version} is outside {req.specifier}"
    assert all(len(h) == 64 for _, hs in lock.values() for h in hs)
    assert all(hs for _, hs in lock.values()), "every locked package carries its hashes"
    assert str(lock["torch"][0]) == "2.13.0+cpu"
    assert "/opt" not in (REPO / "requirements.lock").read_text()  # no machine paths or index options


def test_fast_moving_dependencies_have_upper_bounds():
    deps = {Requirement(d).name: Requirement(d).specifier
            for d in tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]}
    for name in ("warp-lang", "zarr", "lightning", "hydra-core", "manifold3d", "mujoco-core", "numpy", "torch"):
        assert any(s.operator in ("<", "<=", "==") for s in deps[name]), f"{name} has no upper bound"


@pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")
def test_make_installs_from_the_lock(tmp_path):
    cmd = ["make", "-n", "-B", f"VENV={tmp_path / 'v'}", f"STAMP={tmp_path / 'v' / '.installed'}",
           str(tmp_path / "v" / ".installed")]
    text = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=True).stdout
    assert "--require-hashes --no-deps -r requirements.lock" in text and "pip check" in text
    text = subprocess.run([*cmd, "LOCK="], cwd=REPO, capture_output=True, text=True, check=True).stdout
    assert "--require-hashes" not in text and "-e '.[dev]'" in text
