"""What the ``qada`` commands print: user text exactly as written.

Every command module prints through these functions instead of a console of its own, so that:

- a message (a path, a name, a value) is never parsed as rich markup or emoji codes: a path
  holding ``[red]`` or ``[/]`` is printed as it is, and cannot raise;
- a message is never wrapped: without a terminal (a pipe, a file, a test) it is written as one
  plain line whatever ``COLUMNS`` says, and on a terminal it is one logical line that the
  terminal folds (the prefix ``warning:`` or ``error:`` is coloured there);
- a table is rendered by rich, its title and cells as plain text; without a terminal at its
  natural width (no column squeezed), its title on a line of its own;
- progress bars and spinners go to stderr, and only appear on a terminal.

Nothing is created at import: each call builds the small console it needs, on the streams of
the moment (a test capturing ``sys.stdout`` sees everything).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console, RenderableType
from rich.table import Table as RichTable
from rich.text import Text

#: Width a table is laid out in when there is no terminal: wide enough that no table of the
#: commands is squeezed (rich sizes a table to its content, not to this).
UNWRAPPED_WIDTH = 10_000


def _console(stderr: bool = False, width: int | None = None) -> Console:
    """A console on the current stdout or stderr that interprets nothing in strings."""
    return Console(stderr=stderr, markup=False, emoji=False, highlight=False, width=width)


def _line(message: str, *, stderr: bool, prefix: str = "", style: str = "") -> None:
    """``prefix + message`` as one line: plain without a terminal, coloured on one."""
    console = _console(stderr)
    if not console.is_terminal:
        print(prefix + message, file=sys.stderr if stderr else sys.stdout, flush=True)
        return
    if prefix:
        text = Text()
        text.append(prefix, style=style)
        text.append(message)
    else:
        text = Text(message, style=style)
    console.print(text, soft_wrap=True)


def out(message: str) -> None:
    """A result line on stdout (``wrote ...``, a summary)."""
    _line(message, stderr=False)


def note(message: str, style: str = "") -> None:
    """A line on stderr that is not a result (what was read, what was skipped)."""
    _line(message, stderr=True, style=style)


def warning(message: str) -> None:
    """``warning: message`` on stderr."""
    _line(message, stderr=True, prefix="warning: ", style="yellow")


def error(message: str) -> None:
    """``error: message`` on stderr."""
    _line(message, stderr=True, prefix="error: ", style="bold red")


def _plain(value: Any) -> Any:
    return Text(value) if isinstance(value, str) else value


class Table(RichTable):
    """A :class:`rich.table.Table` whose title, headers and cells are plain text (no markup)."""

    def __init__(self, *headers: Any, title: Any = None, **options: Any) -> None:
        super().__init__(*(_plain(header) for header in headers), title=_plain(title), **options)

    def add_column(self, header: Any = "", *args: Any, **options: Any) -> None:
        super().add_column(_plain(header), *args, **options)

    def add_row(self, *cells: Any, **options: Any) -> None:
        super().add_row(*(_plain(cell) for cell in cells), **options)


def show(renderable: RenderableType, min_width: int | None = None) -> None:
    """A table (or another rich renderable) on stdout.

    On a terminal it is laid out in the terminal's width (at least ``min_width``); without one
    at its natural width, and a table's title goes on a plain line above it (rich would wrap it
    to the table's width).
    """
    console = _console()
    if console.is_terminal:
        if min_width is not None and console.width < min_width:
            console = _console(width=min_width)
        console.print(renderable)
        return
    title = getattr(renderable, "title", None)
    if isinstance(renderable, RichTable) and title is not None:
        out(title.plain if isinstance(title, Text) else str(title))
        renderable.title = None
        try:
            _console(width=UNWRAPPED_WIDTH).print(renderable)
        finally:
            renderable.title = title
        return
    _console(width=UNWRAPPED_WIDTH).print(renderable)


def stderr_console() -> Console:
    """The console of progress bars: stderr, nothing interpreted."""
    return _console(stderr=True)


@contextmanager
def status(message: str) -> Iterator[Callable[[str], None]]:
    """A spinner on stderr while a step runs (only on a terminal); yields ``update(message)``."""
    console = stderr_console()
    if not console.is_terminal:  # rich would still end the line it never drew
        yield lambda text: None
        return
    with console.status(Text(message), spinner="dots") as spinner:
        yield lambda text: spinner.update(Text(text))


@contextmanager
def progress(label: str, total: int | None = None) -> Iterator[Callable[..., None]]:
    """A progress bar with ETA on stderr; yields ``advance(done, total=None)``.

    ``label`` is shown as written (it may hold a user's file name). Without a terminal there is
    no bar, and nothing is printed.
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    console = stderr_console()
    if not console.is_terminal:
        yield lambda done, total=None: None
        return
    with Progress(TextColumn("{task.description}", markup=False), BarColumn(),
                  TextColumn("{task.completed}/{task.total}", markup=False),
                  TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task(label, total=total)

        def advance(done: int, total: int | None = None) -> None:
            if total is None:
                bar.update(task, completed=done)
            else:
                bar.update(task, completed=done, total=total)

        yield advance
