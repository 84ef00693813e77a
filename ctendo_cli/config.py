"""Typed configuration: package defaults in ``configs/*.toml``, a user file, then flags.

Resolution order for section ``name`` (later wins):

1. ``configs/<name>.toml`` shipped with ctendo (the documented defaults);
2. the ``[name]`` table of the user's ``ctendo --config FILE.toml``;
3. explicit command-line flags (``None`` means "not given").

The merged dict is validated by a pydantic model with ``extra="forbid"``, so a misspelt
key is an error that names the file and the key, never a silently ignored setting.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from ctendo_cli.errors import CtendoError

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """Base for config models: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


_user_config_path: Path | None = None


def set_user_config(path: str | Path | None) -> None:
    """Called once by the CLI's root callback with the value of ``--config``."""
    global _user_config_path
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise CtendoError("config file not found", p)
        data = _read_toml(p)  # fail early on a broken file or a misspelt section
        known = sorted(q.stem for q in CONFIG_DIR.glob("*.toml"))
        unknown = [k for k in data if k not in known]
        if unknown:
            raise CtendoError(f"unknown section [{unknown[0]}] (sections: "
                              f"{', '.join(known)})", p)
        _user_config_path = p
    else:
        _user_config_path = None


def user_config_path() -> Path | None:
    return _user_config_path


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CtendoError(f"not valid TOML ({exc})", path) from None
    except UnicodeDecodeError:
        raise CtendoError("not valid TOML (not UTF-8 text)", path) from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file's table; :class:`CtendoError` naming it when it is not TOML."""
    return _read_toml(Path(path))


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def load_section(name: str, model: type[M], overrides: dict[str, Any] | None = None, *,
                 file: str | Path | None = None) -> M:
    """Resolve and validate config section ``name`` into ``model``.

    Parameters
    ----------
    name
        Section name: ``configs/<name>.toml`` holds its defaults (as top-level keys) and the
        user's file holds overrides in a ``[name]`` table.
    model
        Pydantic model (a :class:`StrictModel`) to validate into.
    overrides
        Flag values; entries that are ``None`` are ignored.
    file
        Use this TOML file instead of ``configs/<name>.toml`` as the defaults (e.g. a
        user's own ``endoscope.toml``).
    """
    default_path = Path(file) if file is not None else CONFIG_DIR / f"{name}.toml"
    data: dict[str, Any] = _read_toml(default_path) if default_path.is_file() else {}
    if file is not None and not default_path.is_file():
        raise CtendoError("config file not found", default_path)
    source = default_path
    if _user_config_path is not None:
        user = _read_toml(_user_config_path).get(name)
        if user is not None:
            if not isinstance(user, dict):
                raise CtendoError(f"[{name}] must be a table", _user_config_path)
            data = _deep_merge(data, user)
            source = _user_config_path
    given = _flat_keys({k: v for k, v in (overrides or {}).items() if v is not None})
    if overrides:
        data = _deep_merge(data, {k: v for k, v in overrides.items() if v is not None})
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = tuple(str(x) for x in first["loc"])
        where = ".".join(loc)
        if any(loc[:len(k)] == k for k in given):
            # the value came from a command-line flag, not from a file: say so
            flag = "--" + loc[-1].replace("_", "-")
            raise OptionValueError(f"{flag} (config [{name}] {where}): {first['msg']}") from None
        raise CtendoError(f"config [{name}] {where}: {first['msg']}", source) from None


class OptionValueError(CtendoError):
    """A flag's value that its config section refuses (a usage error: exit 2)."""


def _flat_keys(d: dict, prefix: tuple = ()) -> list[tuple[str, ...]]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out += _flat_keys(v, prefix + (str(k),))
        else:
            out.append(prefix + (str(k),))
    return out
