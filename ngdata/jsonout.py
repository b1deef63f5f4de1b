"""Keep a ``--json`` command's stdout machine-readable.

Libraries print to fd 1 on first use (Warp's init banner, native warnings, progress bars that pick
stdout). While :func:`json_stdout` is active, fd 1 and ``sys.stdout`` both point at stderr, and the one
JSON document goes to the saved real stdout when the command is done, so ``cmd --json | jq`` always
parses, whatever the dependencies print.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def json_stdout() -> Iterator[Callable[[Any], None]]:
    """Redirect fd 1 and ``sys.stdout`` to stderr; yield ``emit(doc)``, which writes ``doc`` as JSON to
    the real stdout. Only the last ``emit`` call's document is written (exactly one document)."""
    docs: list[Any] = []
    real_py_stdout = sys.stdout
    try:
        real_py_stdout.flush()
        fd = real_py_stdout.fileno()
    except (AttributeError, ValueError, OSError):  # no real fd (an in-process capture): Python-level only
        fd = None
    saved = None
    if fd is not None:
        saved = os.dup(fd)
        os.dup2(sys.stderr.fileno(), fd)
    sys.stdout = sys.stderr
    try:
        yield docs.append
    finally:
        sys.stdout = real_py_stdout
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        if saved is not None:
            os.dup2(saved, fd)
            os.close(saved)
        if docs:
            text = json.dumps(docs[-1], indent=2, default=_default) + "\n"
            real_py_stdout.write(text)
            real_py_stdout.flush()


def _default(obj: Any) -> Any:
    """JSON for NumPy scalars and arrays and paths, which facts and summaries may hold."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")
