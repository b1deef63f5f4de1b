"""Which hard dependencies have binary wheels for which CPython and platform.

For every dependency in pyproject.toml, at the version requirements.lock pins, ask the package indexes
pip is configured with whether a binary wheel exists for
CPython 3.11, 3.12 and 3.13 on Linux x86_64, Linux aarch64 and macOS arm64. The check is pip's
resolver in dry-run mode with ``--only-binary=:all: --no-deps --python-version X --platform P``, the
same finder as ``pip download``; it reads wheel metadata without downloading the wheels.

    python tools/wheel_table.py [--out docs/wheels.md] [--json FILE]

Prints the Markdown table (stdout) and writes it into ``--out`` between the marker lines.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTHONS = ("3.11", "3.12", "3.13")


def _linux(arch: str) -> list[str]:
    """Every manylinux tag a glibc-2.35 system (Ubuntu 22.04) accepts: pip does not expand them itself."""
    legacy = {"x86_64": ["manylinux1_x86_64", "manylinux2010_x86_64", "manylinux2014_x86_64"],
              "aarch64": ["manylinux2014_aarch64"]}[arch]
    return [f"manylinux_2_{v}_{arch}" for v in range(5, 36)] + legacy


# macOS 15; pip expands a macOS tag to every older release itself
PLATFORMS = {"Linux x86_64": _linux("x86_64"), "Linux aarch64": _linux("aarch64"),
             "macOS arm64": ["macosx_15_0_arm64"]}
BEGIN, END = "<!-- wheel-table:begin -->", "<!-- wheel-table:end -->"


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def locked_versions(lock: Path) -> dict[str, str]:
    """name -> version from a pip-compile lock (local version labels such as +cpu dropped)."""
    out = {}
    for line in lock.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+)==([^\s\\]+)", line)
        if m:
            out[_norm(m.group(1))] = m.group(2).split("+")[0]
    return out


def hard_dependencies(pyproject: Path) -> list[str]:
    deps = tomllib.loads(pyproject.read_text())["project"]["dependencies"]
    return [_norm(re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0]) for d in deps]


def probe(name: str, version: str, python: str, platforms: list[str]) -> str:
    """The wheel file pip would take, or '' where there is none."""
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--quiet", "--ignore-installed",
               "--no-deps", "--only-binary=:all:", "--python-version", python,
               *[a for p in platforms for a in ("--platform", p)],
               "--target", str(Path(tmp) / "t"), "--report", str(report), f"{name}=={version}"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0 or not report.exists():
            return ""
        items = json.loads(report.read_text()).get("install", [])
        return items[0]["download_info"]["url"].rsplit("/", 1)[-1] if items else ""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=None, help="Markdown file to update between the wheel-table markers")
    p.add_argument("--json", default=None, help="also write the raw results here")
    args = p.parse_args()
    versions = locked_versions(ROOT / "requirements.lock")
    deps = hard_dependencies(ROOT / "pyproject.toml")
    jobs = [(d, versions[d], py, label) for d in deps for py in PYTHONS for label in PLATFORMS]
    with ThreadPoolExecutor(8) as pool:
        files = list(pool.map(lambda j: probe(j[0], j[1], j[2], PLATFORMS[j[3]]), jobs))
    found = {(d, py, label): f for (d, _, py, label), f in zip(jobs, files, strict=True)}
    head = "| package | version | " + " | ".join(f"{label} {py}" for label in PLATFORMS for py in PYTHONS) + " |"
    lines = [head, "|" + "---|" * (2 + len(PLATFORMS) * len(PYTHONS))]
    for d in deps:
        cells = []
        for label in PLATFORMS:
            for py in PYTHONS:
                f = found[(d, py, label)]
                cells.append("no" if not f else ("any" if f.endswith("-none-any.whl") else "yes"))
        lines.append(f"| {d} | {versions[d]} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    if args.json:
        Path(args.json).write_text(json.dumps({f"{d} {py} {label}": f for (d, py, label), f in found.items()},
                                              indent=2))
    if args.out:
        path = Path(args.out)
        text = path.read_text()
        if BEGIN not in text or END not in text:
            print(f"wheel_table: {path}: no {BEGIN} ... {END} markers to write between", file=sys.stderr)
            return 2
        pre, rest = text.split(BEGIN, 1)
        path.write_text(pre + BEGIN + "\n" + table + "\n" + END + rest.split(END, 1)[1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
