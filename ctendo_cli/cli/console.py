"""Terminal output shared by the commands: notes and progress on stderr, results on stdout."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Iterable, Iterator, TypeVar

from rich.console import Console

T = TypeVar("T")

_err = Console(stderr=True, highlight=False)
_quiet = False


def set_quiet(quiet: bool) -> None:
    global _quiet
    _quiet = bool(quiet)


def _line(text: str, style: str | None = None) -> None:
    # As given: no wrapping at the terminal's width (soft_wrap), no markup, no :emoji: codes;
    # a long note stays one line (scripts read stderr line by line).
    _err.print(text, markup=False, emoji=False, soft_wrap=True, style=style)


def note(message: str) -> None:
    """A human-readable line on stderr (suppressed by --quiet)."""
    if not _quiet:
        _line(message)


def warn(message: str) -> None:
    """A warning on stderr, shown even with --quiet."""
    _line(f"warning: {message}", style="yellow")


def result(text: str) -> None:
    """Machine-readable output on stdout (e.g. the path of a report)."""
    sys.stdout.write(text.rstrip("\n") + "\n")
    sys.stdout.flush()


def track(items: Iterable[T], description: str, *, total: int | None = None) -> Iterator[T]:
    """Iterate with a progress bar on stderr (none with --quiet or when stderr is no terminal)."""
    if _quiet or not _err.is_terminal:
        yield from items
        return
    from rich.progress import track as rich_track

    yield from rich_track(items, description=description, total=total, console=_err,
                          transient=True)


@contextmanager
def status(message: str) -> Iterator[None]:
    """A spinner on stderr for one long step."""
    if _quiet or not _err.is_terminal:
        yield
        return
    with _err.status(message):
        yield


class _Bar:
    """A progress bar advanced by hand (see :func:`progress_bar`)."""

    def __init__(self, total: int, description: str) -> None:
        self._progress = None
        if _quiet or not _err.is_terminal:
            return
        from rich.progress import Progress

        self._progress = Progress(console=_err, transient=True)
        self._task = self._progress.add_task(description, total=total)
        self._progress.start()

    def advance(self, _item=None) -> None:
        if self._progress is not None:
            self._progress.advance(self._task)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()


def progress_bar(total: int, description: str) -> _Bar:
    """A bar of ``total`` steps on stderr, advanced by ``.advance()`` (none with --quiet or when
    stderr is no terminal); ``.close()`` it."""
    return _Bar(total, description)
