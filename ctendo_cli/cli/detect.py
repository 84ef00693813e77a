"""`ctendo detect-tip` (issue #6): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("detect-tip", help="Not built yet (issue #6).")
def _cmd() -> None:
    not_built("detect-tip", 6)
