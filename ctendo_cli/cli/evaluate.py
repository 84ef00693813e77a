"""`ctendo evaluate` (issue #8): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("evaluate", help="Not built yet (issue #8).")
def _cmd() -> None:
    not_built("evaluate", 8)
