"""`ctendo segment-ct` (issue #2): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("segment-ct", help="Not built yet (issue #2).")
def _cmd() -> None:
    not_built("segment-ct", 2)
