"""Rules every command's options follow, applied once to the whole command tree (one source
of truth instead of a range on each option): a number option takes finite numbers only (the
ranges on options let NaN through, since every comparison with NaN is false), and a seed is
an integer in [0, 2**32 - 1] (what numpy's generators accept) on every command."""

from __future__ import annotations

import math
from typing import get_args

from typer._click.exceptions import BadParameter

SEED_RANGE = (0, 2**32 - 1)


def _check(param, ctx, value):
    items = value if isinstance(value, (tuple, list)) else (value,)
    for v in items:
        if isinstance(v, float) and not math.isfinite(v):
            raise BadParameter(f"{v} is not a finite number", ctx=ctx, param=param)
    if param.name == "seed" and isinstance(value, int) and not isinstance(value, bool):
        lo, hi = SEED_RANGE
        if not lo <= value <= hi:
            raise BadParameter(f"{value} is not in {lo}..{hi} (seeds are non-negative)",
                                     ctx=ctx, param=param)
    return value


def _non_finite(value) -> str | None:
    """The first item of a raw option value (text, or a list of texts) that reads as NaN or
    +-Inf, else None."""
    for v in value if isinstance(value, (tuple, list)) else (value,):
        try:
            if isinstance(v, str) and not math.isfinite(float(v)):
                return v
        except ValueError:
            pass
    return None


def _takes_floats(param) -> bool:
    """Whether the option's annotation is a float (or an optional float, a list of them)."""
    ann = getattr(getattr(param, "type_descriptor", None), "annotation", None)
    kinds = {ann, *get_args(ann)}
    for k in list(kinds):
        kinds |= set(get_args(k))
    return float in kinds


def _wrap(param) -> None:
    process = param.process_value
    floats = _takes_floats(param)

    def process_value(ctx, value):
        try:
            converted = process(ctx, value)
        except BadParameter:
            # An option's range check runs first and would report NaN as out of range
            # ("should be less than or equal to 5"); say what is wrong with it instead.
            bad = _non_finite(value) if floats else None
            if bad is not None:
                raise BadParameter(f"{bad} is not a finite number", ctx=ctx, param=param) from None
            raise
        return _check(param, ctx, converted)

    param.process_value = process_value


def harden(command) -> None:
    """Apply the rules to ``command`` (a click command or group) and every subcommand."""
    for p in command.params:
        _wrap(p)
    for sub in getattr(command, "commands", {}).values():
        harden(sub)
