"""`ctendo register` (issue #5): not built yet."""

from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import not_built


@app.command("register", help="Not built yet (issue #5).")
def _cmd() -> None:
    not_built("register", 5)
