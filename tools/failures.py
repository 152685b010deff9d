"""How a command ends when something goes wrong: bad input (exit 2) or a bug (exit 1).

The rule (:func:`is_bad_input`): an error is the user's when it says what is wrong with the
input, and qada-gtsam's own validation is what says so. So bad input is

- a :class:`~qada_gtsam.tools.bags.BagError` or :class:`~qada_gtsam.config.ConfigError` (the
  project's types for unreadable bags and files);
- an ``OSError`` about a path: missing, existing (outputs are never replaced without
  ``--force``), a directory, not permitted, or any other that names its file;
- a ``ValueError`` raised by a ``raise`` statement in qada-gtsam's code (its validation of
  options, files and logs).

Anything else is internal: a ``numpy.linalg.LinAlgError`` (a ``ValueError``, but a failure of
the computation, never of the input), a ``ValueError`` raised inside numpy, scipy, GTSAM or any
other package, or by a built-in call (``float("x")`` in our code is a check we forgot), and every
other exception. Its one line says it is a bug, what was raised and where (the innermost frame
of qada-gtsam), and how to get the traceback: ``qada --debug`` or ``QADA_DEBUG=1``.
"""

from __future__ import annotations

import dis
import os
import traceback
from contextvars import ContextVar
from types import TracebackType

#: The package whose code counts as the project's (the core, its factors and tools).
PROJECT_PACKAGE = "qada_gtsam"
#: Values of ``QADA_DEBUG`` that turn the tracebacks on.
DEBUG_VALUES = ("1", "true", "yes", "on")
#: OSErrors that are about a path the user gave.
PATH_ERRORS = (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError,
               PermissionError)

_RAISE = dis.opmap["RAISE_VARARGS"]
_debug_option: ContextVar[bool] = ContextVar("qada_debug_option", default=False)


def set_debug(on: bool) -> None:
    """Record ``qada --debug`` for this run."""
    _debug_option.set(on)


def debug_requested() -> bool:
    """``--debug`` was given or ``QADA_DEBUG`` is set to a true value."""
    value = os.environ.get("QADA_DEBUG", "").strip().lower()
    return _debug_option.get() or value in DEBUG_VALUES


def _frames(exc: BaseException) -> list[tuple[TracebackType, str]]:
    """The traceback's entries, outermost first, each with its frame's module name."""
    entries = []
    tb = exc.__traceback__
    while tb is not None:
        entries.append((tb, str(tb.tb_frame.f_globals.get("__name__", "?"))))
        tb = tb.tb_next
    return entries


def _is_project(module: str) -> bool:
    return module == PROJECT_PACKAGE or module.startswith(PROJECT_PACKAGE + ".")


def raised_by_project(exc: BaseException) -> bool:
    """Whether ``exc`` was raised by a ``raise`` statement in qada-gtsam's code (not by a call
    into a C extension or a built-in from it, not inside another package)."""
    frames = _frames(exc)
    if not frames:
        return False
    tb, module = frames[-1]
    code = tb.tb_frame.f_code.co_code
    return _is_project(module) and 0 <= tb.tb_lasti < len(code) and code[tb.tb_lasti] == _RAISE


def is_bad_input(exc: BaseException) -> bool:
    """The module docstring's rule: ``True`` for bad input (exit 2), ``False`` for a bug."""
    from numpy.linalg import LinAlgError

    from qada_gtsam.config import ConfigError
    from qada_gtsam.tools.bags.common import BagError

    if isinstance(exc, (BagError, ConfigError, *PATH_ERRORS)):
        return True
    if isinstance(exc, OSError):
        return exc.filename is not None
    if isinstance(exc, LinAlgError):
        return False
    return isinstance(exc, ValueError) and raised_by_project(exc)


def type_name(exc: BaseException) -> str:
    """``LinAlgError`` as ``numpy.linalg.LinAlgError``; built-ins by their name."""
    kind = type(exc)
    return kind.__qualname__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__qualname__}"


def one_line(text: str) -> str:
    """A message on one line: its lines joined by ``; ``."""
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    return "; ".join(lines)


def location(exc: BaseException) -> str:
    """Where ``exc`` was raised: ``module:function:line`` of the innermost frame of qada-gtsam,
    preceded by the raising module when that is another package's."""
    frames = _frames(exc)
    if not frames:
        return "unknown location"

    def place(entry: tuple[TracebackType, str]) -> str:
        tb, module = entry
        return f"{module}:{tb.tb_frame.f_code.co_name}:{tb.tb_lineno}"

    ours = [entry for entry in frames if _is_project(entry[1])]
    if not ours:
        return place(frames[-1])
    if ours[-1] is frames[-1]:
        return place(ours[-1])
    return f"{frames[-1][1]}, called from {place(ours[-1])}"


def describe(exc: BaseException) -> str:
    """``Type: message (raised in where)`` on one line."""
    message = one_line(str(exc))
    return f"{type_name(exc)}{': ' + message if message else ''} (raised in {location(exc)})"


def bug_message(exc: BaseException) -> str:
    """The one line of an internal failure."""
    return (f"internal error, a bug in qada-gtsam: {describe(exc)}; run with qada --debug "
            "(or QADA_DEBUG=1) for the traceback, and please report it")


def traceback_text(exc: BaseException) -> str:
    """The full traceback of ``exc``, as Python prints it."""
    return "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
