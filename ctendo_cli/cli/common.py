"""Small helpers shared by the command modules."""

from __future__ import annotations

from pathlib import Path

import typer

from ctendo_cli.errors import CtendoError


def require_suffix(path: Path, suffixes: tuple[str, ...], option: str) -> None:
    """Usage error (exit 2) unless ``path`` ends in one of ``suffixes``."""
    if not str(path).endswith(suffixes):
        raise typer.BadParameter(f"must end in {' or '.join(suffixes)}", param_hint=option)


def require_file(path: Path) -> Path:
    """Data error (exit 1) unless ``path`` is an existing file."""
    if not path.is_file():
        raise CtendoError("file not found" if not path.exists() else "not a file", path)
    return path
