"""The typer applications every command module registers on (no maths here).

``app`` is the root (``ctendo ...``); ``simulate_app`` is the ``ctendo simulate ...`` group
where each simulator registers its subcommand from its own module.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
import typer.core
import typer.rich_utils
from rich.columns import Columns
from rich.table import Table
from rich.text import Text

from ctendo_cli import __version__
from ctendo_cli import config as _config
from ctendo_cli.cli import console

# --- help layout (issue #23: usable in an 80-column terminal) --------------------------------
# typer renders --help with rich tables whose cells are cut with "…" when they do not fit; its
# tables (and only its) are swapped here for one whose cells wrap instead: a column of single
# tokens (option names, short names, the required mark) keeps its width, every other column
# wraps at spaces and folds a word longer than the column (a long default) onto the next line.
class _HelpTable(Table):
    def add_row(self, *renderables, **kwargs) -> None:
        for renderable in renderables:
            # an option's help is a Columns of help, [default: ...], [required]; its own grid
            # would cut those with "…"
            if isinstance(renderable, Columns):
                for item in renderable.renderables:
                    if isinstance(item, Text):
                        item.overflow = "fold"
        super().add_row(*renderables, **kwargs)

    def __rich_console__(self, console, options):
        for column in self.columns:
            column.overflow = "fold"
            cells = list(column.cells)
            if cells and all(isinstance(c, (str, Text)) and len(str(c).split()) <= 1
                             for c in cells):
                column.no_wrap = True
        yield from super().__rich_console__(console, options)


typer.rich_utils.Table = _HelpTable
_display_type_rich = typer.core.TyperOption.display_type_rich


def _flag_display_type(self, ctx):
    """A flag (``--quiet``, ``--help``) takes no value: no ``<bool>`` after its name."""
    if self.is_flag or self.count:
        return None
    return _display_type_rich(self, ctx)


typer.core.TyperOption.display_type_rich = _flag_display_type
# -h is --help on the root and, through the context, on every command and subcommand.
_CONTEXT = {"help_option_names": ["--help", "-h"]}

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
    context_settings=_CONTEXT,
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
