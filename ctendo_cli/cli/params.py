"""Rules every command's options follow, applied once to the whole command tree (one source
of truth instead of a range on each option): a number option takes finite numbers only (the
ranges on options let NaN through, since every comparison with NaN is false), and a seed is
an integer in [0, 2**32 - 1] (what numpy's generators accept) on every command."""

from __future__ import annotations

import math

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


def _wrap(param) -> None:
    process = param.process_value

    def process_value(ctx, value):
        return _check(param, ctx, process(ctx, value))

    param.process_value = process_value


def harden(command) -> None:
    """Apply the rules to ``command`` (a click command or group) and every subcommand."""
    for p in command.params:
        _wrap(p)
    for sub in getattr(command, "commands", {}).values():
        harden(sub)
