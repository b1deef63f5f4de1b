"""The one error boundary of the ``ngdata`` and ``ngmodel`` commands (docs/errors.md).

Every command, plain or Hydra app, runs inside :func:`run_guarded`; every Hydra task function is
wrapped by :func:`guard_job` (Hydra would otherwise print its own traceback for what the task raises).
An exception becomes one line on stderr and an exit code:

=====================================================  ====  ==========================================
exception                                              exit  line
=====================================================  ====  ==========================================
:class:`~ngdata.errors.NgDataError` (bad input)        2     ``PROG: error: MESSAGE``
Hydra / OmegaConf config error (key, type, override)   2     ``PROG: error: KEY: what is wrong``
:class:`OSError` (missing file, permission, ...)       2     ``PROG: error: PATH: reason``
:class:`KeyboardInterrupt`                             130   ``PROG: interrupted``
:class:`BrokenPipeError` on stdout (``| head``)        141   none (the reader stopped reading: quiet)
anything else (a bug)                                  1     ``PROG: internal error: Type: message ...``
=====================================================  ====  ==========================================

With ``NG_TRACEBACK=1`` in the environment the exception is re-raised instead (the full traceback).
"""

from __future__ import annotations

import errno
import functools
import io
import os
import sys
from collections.abc import Callable
from pathlib import Path

from ngdata.errors import NgDataError

#: Set to 1 to see the traceback of any error instead of its one line.
TRACEBACK_ENV = "NG_TRACEBACK"

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
#: A command whose stdout reader went away (``ngdata objects --all | head -5``): 128 + SIGPIPE, what a
#: shell reports for a command killed by SIGPIPE (``yes | head``), and no line.
EXIT_BROKEN_PIPE = 141

#: The hint for an override Hydra's lexer or parser cannot read (non-ASCII letters, spaces, brackets).
QUOTE_HINT = ("quote the value, e.g. 'objects=[\"/path with spaces.stl\"]' or 'out=\"/tmp/Коробка\"' "
              "(single quotes for the shell, double quotes for Hydra)")

#: Lines of OmegaConf's and Hydra's messages that only repeat what the first line says.
_DETAIL_PREFIXES = ("full_key:", "object_type=", "reference_type=", "See https://hydra.cc")


def traceback_wanted() -> bool:
    return os.environ.get(TRACEBACK_ENV, "").strip() not in ("", "0")


class ReportedError(Exception):
    """An error already reported on stderr (by a Hydra job run in another process): only its exit code
    is left to pass on."""

    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


def _one_line(text: str) -> str:
    """A multi-line library message as one line: detail lines dropped, tab-indented option lists joined."""
    parts: list[str] = []
    for raw in str(text).splitlines():
        line = raw.strip()
        if not line or line.startswith(_DETAIL_PREFIXES):
            continue
        if line.startswith("Config search path"):
            break
        if raw.startswith(("\t", "    ")) and parts:  # an indented list: options of a config group
            parts[-1] += (" " if parts[-1].endswith(":") else ", ") + line
        else:
            parts.append(line)
    joined = ""
    for p in parts:
        joined += p if not joined else (" " if joined.endswith((".", ":", ";")) else "; ") + p
    return joined or type(text).__name__


def _omegaconf_line(exc) -> str:
    msg = _one_line(str(exc))
    key = getattr(exc, "full_key", None)
    if key and f"'{key}'" not in msg:
        return f"{key}: {msg}"
    return msg


#: The name a write error of the CLI's stdout carries as its file name (what the error line names).
STDOUT_NAME = "<stdout>"


class _NamedStdout(io.TextIOWrapper):
    """The CLI's stdout: a write or flush that fails without a file name (a full disk ``[Errno 28]``, a
    broken pipe, an I/O error) names ``<stdout>``, so that the error line says which file failed."""

    def write(self, text):
        try:
            return super().write(text)
        except OSError as exc:
            raise _name_stdout(exc) from None

    def flush(self):
        try:
            return super().flush()
        except OSError as exc:
            raise _name_stdout(exc) from None


def _name_stdout(exc: OSError) -> OSError:
    if exc.filename is None:
        exc.filename = STDOUT_NAME
    return exc


def prepare_streams() -> None:
    """At a CLI's start: stdout and stderr write a character their encoding lacks as a backslash escape
    (``PYTHONIOENCODING=ascii`` with a non-ASCII store path or object name) instead of failing, and the
    process's own stdout becomes a :class:`_NamedStdout` (its write errors name it)."""
    out = sys.stdout
    if type(out) is io.TextIOWrapper and out is sys.__stdout__:
        try:
            enc, lb, wt = out.encoding, out.line_buffering, out.write_through
            out.flush()
            sys.stdout = sys.__stdout__ = _NamedStdout(out.detach(), encoding=enc, errors="backslashreplace",
                                                       line_buffering=lb, write_through=wt)
        except (AttributeError, ValueError, OSError):
            pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.reconfigure(errors="backslashreplace")
        except (AttributeError, ValueError, OSError):  # not a text file of its own (a test's capture, closed)
            pass


def _failing_stream(exc: OSError) -> str | None:
    """"stdout" where ``exc`` came from writing the CLI's stdout (named so by :class:`_NamedStdout`, or a
    broken pipe whose reader has gone)."""
    if exc.filename == STDOUT_NAME:
        return "stdout"
    if exc.filename is None and exc.errno == errno.EPIPE and _pipe_reader_gone(sys.stdout):
        return "stdout"
    return None


def _pipe_reader_gone(stream) -> bool:
    import select

    try:
        poller = select.poll()
        poller.register(stream.fileno(), select.POLLOUT)
        return any(ev & select.POLLERR for _, ev in poller.poll(0))
    except (AttributeError, ValueError, OSError):
        return False


def _silence_stdout() -> None:
    """Point stdout at /dev/null: the interpreter's flush at exit does not fail on the broken pipe again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, ValueError, OSError):
        pass


def _os_line(exc: OSError) -> str:
    path = exc.filename
    reason = exc.strerror or str(exc)
    stream = _failing_stream(exc)
    if stream is not None:
        return f"{stream}: {reason} (writing the command's output)"
    if path is None:
        return _one_line(str(exc))
    if exc.errno in (errno.EEXIST, errno.ENOTDIR):
        p = Path(os.fsdecode(path))
        for q in (p, *p.parents):  # the part of the path that is a file where a folder is needed
            if q.exists():
                if not q.is_dir():
                    return f"{os.fsdecode(path)}: {q} is a file, not a folder"
                break
    line = f"{os.fsdecode(path)}: {reason}"
    if exc.filename2 is not None:
        line += f" ({os.fsdecode(exc.filename2)})"
    return line


def describe(exc: BaseException) -> tuple[int, str]:
    """The exit code and the one-line message (without the program name) for ``exc``."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED, "interrupted"
    if isinstance(exc, NgDataError):
        return EXIT_BAD_INPUT, "error: " + _one_line(str(exc))
    if isinstance(exc, OmegaConfBaseException):
        return EXIT_BAD_INPUT, "error: " + _omegaconf_line(exc)
    if isinstance(exc, HydraException):  # before OSError: MissingConfigException is an IOError
        from hydra.errors import OverrideParseException

        line = _one_line(str(exc))
        if isinstance(exc, OverrideParseException):
            if exc.override and exc.override in line:  # "LexerNoViableAltException: OVERRIDE ^": Hydra's lexer
                line = ("Hydra cannot read it: a character (a non-ASCII letter, a space, a bracket) its "
                        "unquoted values do not allow" if "LexerNoViableAlt" in line else line.split(":", 1)[0])
            if exc.override:
                line = f"override {exc.override!r}: {line.removesuffix(' ^').removesuffix(', ^')}"
            line += f"; {QUOTE_HINT}"
        cause = exc.__cause__
        if isinstance(cause, OmegaConfBaseException):
            line += (" " if line.endswith((".", ":")) else ": ") + _omegaconf_line(cause)
        elif isinstance(cause, NgDataError | OSError):
            line += ": " + describe(cause)[1].removeprefix("error: ")
        return EXIT_BAD_INPUT, "error: " + line
    if isinstance(exc, OSError):
        return EXIT_BAD_INPUT, "error: " + _os_line(exc)
    return EXIT_INTERNAL, (f"internal error: {type(exc).__name__}: {_one_line(str(exc))} "
                           f"(set {TRACEBACK_ENV}=1 to see the traceback)")


def _broken_stdout(exc: BaseException) -> bool:
    return isinstance(exc, BrokenPipeError) and _failing_stream(exc) == "stdout"


def report(prog: str, exc: BaseException) -> int:
    """Print ``exc`` as one line on stderr; returns the exit code. A broken pipe on stdout (its reader
    stopped reading) ends quietly: no line, exit 141."""
    if _broken_stdout(exc):
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    code, line = describe(exc)
    try:
        sys.stdout.flush()
    except OSError:  # stdout itself failed (disk full): the line on stderr names it
        pass
    sys.stderr.write(f"{prog}: {line}\n")  # the CLI's one line (this module is the CLIs' boundary)
    sys.stderr.flush()
    return code


def run_guarded(prog: str, fn: Callable[..., int | None], *args, **kwargs) -> int:
    """``fn(*args, **kwargs)`` inside the error boundary: its return value (None: 0), or the exit code of
    the exception it raised, reported as one line (re-raised instead under ``NG_TRACEBACK=1``)."""
    prepare_streams()
    try:
        rc = fn(*args, **kwargs) or EXIT_OK
        sys.stdout.flush()  # a write error of the output's last buffer is reported here, not at exit
        return rc
    except ReportedError as exc:
        if traceback_wanted():
            raise
        return exc.code
    except (Exception, KeyboardInterrupt) as exc:
        if traceback_wanted():
            raise
        return report(prog, exc)


class HydraStatus:
    """The exit code of a Hydra app's jobs run in this process (the first failing job's code)."""

    def __init__(self):
        self.pid = os.getpid()
        self.rc = EXIT_OK
        self.failed = 0

    def fail(self, code: int) -> None:
        self.failed += 1
        if self.rc == EXIT_OK:
            self.rc = code


def _job_label(prog: str) -> str:
    """``prog``, with the job's number and overrides in a sweep (``-m``)."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hc = HydraConfig.get()
        if hc.mode == RunMode.MULTIRUN:
            return f"{prog} (job {hc.job.num}: {' '.join(hc.overrides.task)})"
    except Exception:  # noqa: BLE001  (no Hydra config: the plain name)
        pass
    return prog


def guard_job(prog: str, status: HydraStatus):
    """Decorator for a Hydra task function: an exception is reported as one line and its code kept in
    ``status``, so a sweep goes on with its next job. The function's own return value (an int) is taken as
    its exit code. In a job that runs in another process (joblib, SLURM launchers) the code is passed back
    as a :class:`ReportedError`, which Hydra's sweeper raises when the sweep's jobs are done."""

    def deco(fn):
        @functools.wraps(fn)  # keeps the module Hydra names the job after
        def task(cfg):
            try:
                rc = fn(cfg) or EXIT_OK
            except Exception as exc:  # KeyboardInterrupt passes: it stops a sweep
                if traceback_wanted():
                    raise
                rc = report(_job_label(prog), exc)
            if rc != EXIT_OK:
                if os.getpid() != status.pid:
                    raise ReportedError(rc)
                status.fail(rc)

        return task

    return deco


def run_hydra(main: Callable[[], None], prog: str, argv: list[str], status: HydraStatus) -> int:
    """Run a ``@hydra.main`` function on ``argv``; returns its jobs' exit code. Hydra's own errors
    (composing the config: an unknown key, a wrong type, a bad override) are raised, not printed by Hydra,
    so that :func:`run_guarded` reports them in one line."""
    old_argv, old_env = sys.argv, os.environ.get("HYDRA_FULL_ERROR")
    sys.argv = [prog, *argv]
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        main()
    finally:
        sys.argv = old_argv
        if old_env is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = old_env
    return status.rc


def override_value(argv: list[str], key: str) -> str | None:
    """The value of a plain ``key=VALUE`` override in ``argv`` (None where absent, a sweep or an
    interpolation): lets a command check a path before Hydra creates folders from it."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    args = [a for a in argv if not a.startswith("-") and "=" in a]
    found = None
    for ov in OverridesParser.create().parse_overrides(args):  # a bad override raises, reported in one line
        if ov.key_or_group == key and ov.package is None and not ov.is_sweep_override() and not ov.is_delete():
            value = ov.value()
            if isinstance(value, str) and "${" not in value:
                found = value
    return found
