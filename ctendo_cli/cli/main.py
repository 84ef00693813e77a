"""Entry point of the ``ctendo`` console script.

Importing a command module registers its commands on :data:`ctendo_cli.cli.app.app`; the
order below is the order of the pipeline in ``ctendo --help``. Exit codes: 0 ok, 1 bad data
or a failed stage (one line on stderr naming the file and the problem), 2 usage.
"""

from __future__ import annotations

import os
import sys

from ctendo_cli.cli.app import app
from ctendo_cli.config import OptionValueError
from ctendo_cli.errors import CtendoError, Interrupted

# Registration order = order in --help.
from ctendo_cli.cli import phantom as _phantom  # noqa: F401,E402
from ctendo_cli.cli import segment as _segment  # noqa: F401,E402
from ctendo_cli.cli import landmarks as _landmarks  # noqa: F401,E402
from ctendo_cli.cli import plan as _plan  # noqa: F401,E402
from ctendo_cli.cli import register as _register  # noqa: F401,E402
from ctendo_cli.cli import calibrate as _calibrate  # noqa: F401,E402
from ctendo_cli.cli import detect as _detect  # noqa: F401,E402
from ctendo_cli.cli import train_tip as _train_tip  # noqa: F401,E402
from ctendo_cli.cli import control as _control  # noqa: F401,E402
from ctendo_cli.cli import evaluate as _evaluate  # noqa: F401,E402
from ctendo_cli.cli import sweep as _sweep  # noqa: F401,E402


def _error(message: str) -> None:
    print(f"ctendo: error: {' '.join(str(message).split())}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI and return its exit code: 0 ok; 1 bad data or a failed stage, 2 a usage
    mistake, each with one line on stderr; 130 interrupted."""
    import typer

    from ctendo_cli.cli.params import harden

    global _depth
    command = typer.main.get_command(app)
    harden(command)
    _quiet_libraries()
    outer = _depth == 0  # a stage run inside another command (a sweep's case) leaves signals to it
    restore = _stop_on_sigterm() if outer else (lambda: None)
    _depth += 1
    try:
        rv = command.main(args=argv, prog_name="ctendo", standalone_mode=False)
    except (Interrupted, KeyboardInterrupt):
        if not outer:
            raise
        _error("interrupted; outputs of the unfinished stage were not written")
        return 130
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except typer._click.exceptions.UsageError as exc:
        hint = f" (see `{exc.ctx.command_path} -h`)" if exc.ctx is not None else ""
        _error(exc.format_message() + hint)
        return 2
    except typer._click.exceptions.ClickException as exc:
        _error(exc.format_message())
        return exc.exit_code or 1
    except typer.Abort:
        _error("interrupted")
        return 130
    except OptionValueError as exc:
        _error(str(exc))
        return 2
    except CtendoError as exc:
        _error(str(exc))
        return 1
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        _error(f"{exc.filename}: {exc.strerror}")
        return 1
    except MemoryError:
        _error("out of memory (a count or size too large for this machine?)")
        return 1
    except Exception as exc:  # a bug: one line for the user, the traceback on request
        if os.environ.get("CTENDO_DEBUG"):
            raise
        _error(f"internal error {exc.__class__.__name__}: {exc} (a bug in ctendo; "
               "CTENDO_DEBUG=1 shows the traceback)")
        return 1
    finally:
        _depth -= 1
        restore()
    return rv if isinstance(rv, int) and not isinstance(rv, bool) else 0


_depth = 0  # main() calls in progress in this process (run_captured nests them)


def _quiet_libraries() -> None:
    """Libraries' Python warnings (pydicom on odd attribute values, numpy on NaN arithmetic)
    and log lines stay off the user's stderr: ctendo's readers report what matters in their
    own line. ``CTENDO_DEBUG=1`` keeps them."""
    import logging
    import warnings

    if os.environ.get("CTENDO_DEBUG"):
        return
    warnings.simplefilter("ignore")
    for name in ("pydicom", "nibabel", "matplotlib", "PIL", "distributed", "open3d"):
        logging.getLogger(name).setLevel(logging.ERROR)
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")


def _stop_on_sigterm():
    """SIGTERM raises :class:`Interrupted` (as Ctrl-C raises KeyboardInterrupt), so a stage's
    staged outputs are removed on the way out; returns the function that restores the old
    handler. Only in the main thread (signal handlers cannot be set elsewhere)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def stop(signum, frame):
        raise Interrupted(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, stop)
    return lambda: signal.signal(signal.SIGTERM, old)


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
    # `python -m ctendo_cli.cli.main`: run the imported module's entry, not this copy's, so
    # the process has one set of this module's state (``_depth``) whoever imports it
    from ctendo_cli.cli.main import console as _console

    _console()
