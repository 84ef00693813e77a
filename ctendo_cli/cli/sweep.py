"""`ctendo sweep` (issue #22): a study of many cases on Dask, resumable, summarised per axis.

Glue only: flags -> :func:`ctendo_cli.sweep.run.run_sweep` with the CLI's in-process stage
runner (:func:`ctendo_cli.cli.main.run_captured`).
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli.app import app
from ctendo_cli.errors import CtendoError, Interrupted
from ctendo_cli.sweep import CONNECT_TIMEOUT_S


@app.command(
    "sweep",
    no_args_is_help=True,
    help=(
        "Run a study of many cases (closed-loop runs over phantom seeds x noise seeds x named "
        "configurations, or segment-ct + landmarks + plan over a folder of CT scans) on Dask, "
        "from a laptop to a cluster.\n\n"
        "Each case runs the ctendo commands into DIR/cases/<case id>/ exactly as they would "
        "on their own. A case already done with the same inputs and configs is skipped, so an "
        "interrupted sweep resumes; a failed case is recorded and the others go on; a worker "
        "that dies is replaced and its case run again. Writes DIR/summary.json, DIR/summary.md "
        "(a table per axis, 95 % intervals) and DIR/figures/. Sweep files: configs/sweeps/.\n\n"
        "Example: ctendo sweep configs/sweeps/closed-loop.toml --out-dir out/sweep/closed-loop"
    ),
)
def sweep_cmd(
    sweep_file: Annotated[Path, typer.Argument(help="SWEEP.toml (see configs/sweeps/).", dir_okay=False)],
    out_dir: Annotated[Path, typer.Option("--out-dir", help="Folder for cases/, summary.json, "
                                          "summary.md, figures/.", file_okay=False,
                                          rich_help_panel="Outputs")],
    scheduler: Annotated[str, typer.Option(
        "--scheduler", help="local (a Dask LocalCluster), none (serial, in this process) or "
        "the address of a Dask scheduler (tcp://host:8786).")] = "local",
    workers: Annotated[Optional[int], typer.Option(
        "--workers", min=1, max=1024, help="LocalCluster worker processes (default: one per core).")] = None,
    connect_timeout: Annotated[float, typer.Option(
        "--connect-timeout", min=1.0, max=3600.0,
        help="Seconds to wait for a --scheduler address to answer.")] = CONNECT_TIMEOUT_S,
) -> None:
    from ctendo_cli.cli.main import run_captured
    from ctendo_cli.sweep.run import run_sweep
    from ctendo_cli.sweep.spec import load_sweep

    if out_dir.exists() and not out_dir.is_dir():
        raise typer.BadParameter("exists and is not a folder", param_hint="--out-dir")
    spec = load_sweep(sweep_file)
    progress: dict = {"total": 0}

    def on_start(n: int) -> None:
        progress["total"] = n
        progress["bar"] = console.progress_bar(n, f"sweep {spec.name}")

    def on_done(rec: dict) -> None:
        progress["bar"].advance(rec)
        if rec["status"] != "ok":
            console.warn(f"{rec['id']}: {rec.get('error', '')}")

    def on_signal(signum, frame):  # Ctrl-C, or a batch system's SIGTERM
        raise Interrupted(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        s = run_sweep(spec, out_dir, runner=run_captured, scheduler=scheduler, workers=workers,
                      log=console.note, on_start=on_start, on_done=on_done, connect_timeout_s=connect_timeout)
    except (Interrupted, KeyboardInterrupt):
        from ctendo_cli.sweep.cases import RECORD

        kept = sum(1 for _ in (out_dir / "cases").rglob(RECORD)) if (out_dir / "cases").is_dir() else 0
        raise CtendoError(f"interrupted: {kept} of {progress['total']} cases recorded and kept; "
                          "run the same command again to resume", out_dir) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if "bar" in progress:
            progress["bar"].close()
    console.note(f"{s['n_cases']} cases ({s['n_skipped']} already done, {s['n_failed']} failed) in "
                 f"{s['wall_s']:.0f} s on {s['scheduler']}; summary {out_dir / 'summary.md'}")
    console.result(str(out_dir / "summary.json"))
