"""The typer applications every command module registers on (no maths here).

``app`` is the root (``ctendo ...``); ``simulate_app`` is the ``ctendo simulate ...`` group
where each simulator registers its subcommand from its own module.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli import __version__
from ctendo_cli import config as _config
from ctendo_cli.cli import console

app = typer.Typer(
    name="ctendo",
    help=(
        "CT-guided autonomous navigation of a robotic flexible endoscope into the maxillary "
        "sinus. Stages read and write files; chain them with `make demo`.\n\n"
        "Pipeline: phantom -> segment-ct -> plan -> simulate markers -> register -> simulate "
        "calib-data -> calibrate -> detect-tip -> run-control -> evaluate."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
    rich_markup_mode="rich",
)

simulate_app = typer.Typer(
    help="Simulators of the bench: stereo-camera markers, calibration data, C-arm X-ray frames.",
    no_args_is_help=True,
)
app.add_typer(simulate_app, name="simulate")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ctendo {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    config: Annotated[Optional[Path], typer.Option(
        "--config", help="TOML file whose \\[section] tables override configs/*.toml defaults.",
        dir_okay=False)] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars or notes.")] = False,
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Global options; see each command's --help for an example."""
    console.set_quiet(quiet)
    _config.set_user_config(config)
