"""Small dense linear programs, solved by HiGHS through ``highspy`` (the solver behind scipy's
``linprog(method="highs")``), without ``linprog``'s per-call checks.

The sampler solves thousands of tiny programs per (object, hand) pair (force closure, the squeeze
test): seven to thirty rows, a few hundred columns, about a millisecond of simplex each, to which
``linprog``'s argument validation and option handling added 2-3x (``bench/sampler.py --lp``). One
solver object per thread is reused; every call starts from a cleared model (no warm start), so a
program's answer does not depend on the programs solved before it.

    minimise c x  subject to  A_eq x = b_eq,  A_ub x <= b_ub,  lower <= x <= upper
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from dataclasses import dataclass

import highspy
import numpy as np

_local = threading.local()


@dataclass
class LPResult:
    """``optimal``: a solution was found (False: infeasible, unbounded or failed); ``x`` (N,) and
    ``fun`` (the objective) when optimal, else None."""

    optimal: bool
    x: np.ndarray | None
    fun: float | None


def _solver():
    h = getattr(_local, "highs", None)
    if h is None:
        with _quiet_stdout():  # HiGHS prints its banner from the constructor, before silent()
            h = highspy.Highs()
        h.silent()
        _local.highs = h
    return h


@contextlib.contextmanager
def _quiet_stdout():
    """Discard what C code writes to file descriptor 1 (where that can be done) in the block."""
    try:
        sys.stdout.flush()
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (captured, closed): nothing to hide
        yield
        return
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _add_rows(h, A: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
    m, n = A.shape
    if m == 0:
        return
    rows, cols = np.nonzero(A)
    starts = np.searchsorted(rows, np.arange(m)).astype(np.int32)
    h.addRows(m, lower, upper, len(cols), starts, cols.astype(np.int32), A[rows, cols])


def solve_lp(c, A_eq=None, b_eq=None, A_ub=None, b_ub=None, lower=0.0, upper=None) -> LPResult:
    """Solve the program above (dense arrays; ``lower`` / ``upper`` scalars or (N,), ``upper=None``
    unbounded; HiGHS's infinity is IEEE inf)."""
    c = np.asarray(c, float)
    n = len(c)
    lo = np.array(np.broadcast_to(np.asarray(lower, float), (n,)))
    hi = np.full(n, np.inf) if upper is None else np.array(np.broadcast_to(np.asarray(upper, float), (n,)))
    h = _solver()
    h.clearModel()
    empty = np.zeros(0, np.int32)
    h.addCols(n, c, lo, hi, 0, empty, empty, np.zeros(0))
    if A_eq is not None:
        b = np.asarray(b_eq, float)
        _add_rows(h, np.asarray(A_eq, float).reshape(len(b), n), b, b)
    if A_ub is not None:
        b = np.asarray(b_ub, float)
        _add_rows(h, np.asarray(A_ub, float).reshape(len(b), n), np.full(len(b), -np.inf), b)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return LPResult(False, None, None)
    return LPResult(True, np.asarray(h.getSolution().col_value, float), float(h.getInfo().objective_function_value))
