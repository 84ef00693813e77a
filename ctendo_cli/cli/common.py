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


def require_detect_method(method: str | None, option: str) -> None:
    """Usage error unless ``method`` is a registered tip detector (plugins register their own,
    so the choices are the registry's, not a fixed enum)."""
    if method is None:
        return
    from ctendo_cli.vision.detector import SEGMENTERS

    if method not in SEGMENTERS:
        raise typer.BadParameter(f"{method!r} is not one of {', '.join(SEGMENTERS)}",
                                 param_hint=option)


def int_list(text: str | None, option: str) -> list[int]:
    """Comma-separated integers of a flag (``"1,2, 3"``); empty or None: none."""
    if not text:
        return []
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise typer.BadParameter("must be comma-separated integers, e.g. 1,2,3", param_hint=option)
