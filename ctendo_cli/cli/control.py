"""`ctendo run-control` (issue #7): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("run-control", help="Not built yet (issue #7).")
def _cmd() -> None:
    not_built("run-control", 7)
