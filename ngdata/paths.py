"""Checks of the paths a command is given, made before any work (each failure names the setting)."""

from __future__ import annotations

import os
from pathlib import Path

from ngdata.errors import NgDataError


def check_out_dir(path: str | os.PathLike, what: str = "out") -> Path:
    """Refuse an output folder that cannot be one: an existing file, a path through a file, or a folder
    (the nearest existing one where it is still to be made) that this user cannot write in. Returns the
    path; creates nothing."""
    p = Path(os.fspath(path)).expanduser()
    if p.exists() and not p.is_dir():
        raise NgDataError(f"{what}={path}: an existing file, not a folder")
    q = p
    while not q.exists() and q != q.parent:  # the nearest existing folder, where the writes begin
        q = q.parent
    if not q.is_dir():
        raise NgDataError(f"{what}={path}: {q} is a file, not a folder")
    if not os.access(q, os.W_OK | os.X_OK):
        raise NgDataError(f"{what}={path}: cannot write in {q} (permission denied)")
    store = enclosing_store(p)
    if store is not None:
        raise NgDataError(f"{what}={path}: inside the dataset store {store}; a store holds only its own "
                          "files (write elsewhere)")
    return p


def enclosing_store(path: str | os.PathLike) -> Path | None:
    """The ngdata dataset store (a folder whose zarr.json says ``"schema": "ngdata.dataset"``) that
    ``path`` is or lies inside, or None."""
    import json

    p = Path(os.fspath(path)).expanduser()
    real = p.resolve()  # through symbolic links: a link into a store is inside it
    for q in dict.fromkeys((p.absolute(), *p.absolute().parents, real, *real.parents)):
        meta = q / "zarr.json"
        if meta.is_file():
            try:
                doc = json.loads(meta.read_text())
            except (OSError, ValueError):
                continue
            if isinstance(doc, dict) and (doc.get("attributes") or {}).get("schema") == "ngdata.dataset":
                return q
    return None


def check_input_exists(path: str | os.PathLike, what: str) -> Path:
    """Refuse an input path that does not exist, naming the setting."""
    p = Path(os.fspath(path)).expanduser()
    if not p.exists():
        raise NgDataError(f"{what}={path}: no such file or folder")
    return p
