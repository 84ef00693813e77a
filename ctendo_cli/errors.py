"""The one exception type that the CLI turns into exit code 1 and a one-line message."""

from __future__ import annotations

from pathlib import Path


class CtendoError(Exception):
    """Bad input data or a stage that failed for a reason the user can act on.

    Parameters
    ----------
    message
        What is wrong, in words a user understands (no traceback is shown).
    path
        The file or folder the problem is about, named first in the message.
    """

    def __init__(self, message: str, path: str | Path | None = None):
        self.message = message
        self.path = None if path is None else Path(path)
        super().__init__(self.__str__())

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path is not None else self.message


class Interrupted(BaseException):
    """A stop asked for by a signal (SIGINT, SIGTERM) during a long command.

    A ``BaseException``, so no stage's error handling (nor click's own handling of Ctrl-C,
    which turns it into a failed command) mistakes it for a failure of the work in hand: it
    travels up to the command that installed the handler.
    """
