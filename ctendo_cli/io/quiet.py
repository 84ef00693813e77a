"""Keep native libraries' own stderr lines (urdfdom, libpng, OpenCV, open3d) out of the
user's terminal: ctendo reports the problem in its one line instead.

:func:`native_stderr` redirects the process's file descriptor 2 (where C and C++ code writes,
past Python's ``sys.stderr``) into a temporary file for the length of a block and hands the
captured text back, so a caller can fold it into its own message.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from typing import Iterator


class Captured:
    """What a :func:`native_stderr` block wrote (``text``, filled when the block ends)."""

    text: str = ""

    def summary(self, limit: int = 160) -> str:
        """The captured lines joined into one, shortened to ``limit`` characters."""
        one = " ".join(line.strip() for line in self.text.splitlines() if line.strip())
        return one if len(one) <= limit else one[: limit - 3] + "..."


@contextlib.contextmanager
def native_stderr() -> Iterator[Captured]:
    """Capture fd 2 for the block (a no-op where fd 2 cannot be duplicated)."""
    cap = Captured()
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield cap
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield cap
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            cap.text = tmp.read().decode("utf-8", "replace")
