"""Entry point of the ``ctendo`` console script.

Importing a command module registers its commands on :data:`ctendo_cli.cli.app.app`; the
order below is the order of the pipeline in ``ctendo --help``. Exit codes: 0 ok, 1 bad data
or a failed stage (one line on stderr naming the file and the problem), 2 usage.
"""

from __future__ import annotations

import os
import sys

from ctendo_cli.cli.app import app
from ctendo_cli.errors import CtendoError

# Registration order = order in --help.
from ctendo_cli.cli import phantom as _phantom  # noqa: F401,E402
from ctendo_cli.cli import segment as _segment  # noqa: F401,E402
from ctendo_cli.cli import landmarks as _landmarks  # noqa: F401,E402
from ctendo_cli.cli import plan as _plan  # noqa: F401,E402
from ctendo_cli.cli import register as _register  # noqa: F401,E402
from ctendo_cli.cli import calibrate as _calibrate  # noqa: F401,E402
from ctendo_cli.cli import detect as _detect  # noqa: F401,E402
from ctendo_cli.cli import control as _control  # noqa: F401,E402
from ctendo_cli.cli import evaluate as _evaluate  # noqa: F401,E402
from ctendo_cli.cli import sweep as _sweep  # noqa: F401,E402


def main(argv: list[str] | None = None) -> int:
    """Run the CLI and return its exit code; :class:`CtendoError` and missing files become 1."""
    try:
        app(args=argv, prog_name="ctendo")
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except CtendoError as exc:
        print(f"ctendo: error: {exc}", file=sys.stderr)
        return 1
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"ctendo: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 1
    return 0


def run_captured(argv: list[str]) -> tuple[int, str]:
    """:func:`main` in this process with its stdout dropped and its stderr returned:
    ``(exit code, stderr)``. The stage runner of ``ctendo sweep``'s cases."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(list(argv))
    return code, err.getvalue()


def run(argv: list[str] | None = None) -> None:
    """In-process entry (tests, scripts): :func:`main`, then ``SystemExit`` with its code."""
    sys.exit(main(argv))


def console() -> None:
    """The ``ctendo`` console script: :func:`main`, then a process exit that stays quiet."""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    if "ompl" in sys.modules:
        # nanobind (OMPL's bindings) prints "leaked instance" warnings during interpreter
        # teardown; they are noise for users, so the process ends without the teardown once
        # its output is flushed. Only here: in-process callers (pytest) must not be killed.
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console()
