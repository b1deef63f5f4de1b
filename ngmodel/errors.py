"""User-facing errors of ngmodel (the CLI prints them without a traceback)."""

from ngdata.errors import NgDataError


class NgModelError(NgDataError):
    """A bad input to training, evaluation or a downstream task; the message names it."""
