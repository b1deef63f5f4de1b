"""User-facing errors of ngmodel (the CLI prints them without a traceback)."""

import math

from ngdata.errors import NgDataError


class NgModelError(NgDataError):
    """A bad input to training, evaluation or a downstream task; the message names it."""


def _is_number(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)


def require(ok: bool, key: str, value, what: str) -> None:
    """Refuse the setting ``key=value`` unless ``ok``: one line, ``KEY=VALUE: WHAT``."""
    if not ok:
        raise NgModelError(f"{key}={value!r}: {what}")


def require_number(key: str, value, low: float | None = None, high: float | None = None, *,
                   low_open: bool = False, whole: bool = False) -> None:
    """``key=value`` must be a finite number (a whole one if ``whole``) >= ``low`` (> with ``low_open``) and
    <= ``high``."""
    ok = _is_number(value) and (not whole or float(value).is_integer())
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        kind = "a whole number" if whole else "a finite number"
        bounds = []
        if low is not None:
            bounds.append(f"{'>' if low_open else '>='} {low:g}")
        if high is not None:
            bounds.append(f"<= {high:g}")
        raise NgModelError(f"{key}={value!r}: must be {kind}{' ' + ' and '.join(bounds) if bounds else ''}")
