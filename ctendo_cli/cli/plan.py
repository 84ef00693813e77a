"""`ctendo plan` (issue #3): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("plan", help="Not built yet (issue #3).")
def _cmd() -> None:
    not_built("plan", 3)
