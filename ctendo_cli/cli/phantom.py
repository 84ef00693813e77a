"""`ctendo phantom` (issue #2): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("phantom", help="Not built yet (issue #2).")
def _cmd() -> None:
    not_built("phantom", 2)
