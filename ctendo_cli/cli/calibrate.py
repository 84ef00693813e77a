"""`ctendo calibrate` (issue #4): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("calibrate", help="Not built yet (issue #4).")
def _cmd() -> None:
    not_built("calibrate", 4)
