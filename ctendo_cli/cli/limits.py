"""Bounds on the work a command line can ask for, checked before any work starts: counts and
sizes whose outputs would not fit in memory are a usage error (exit 2) naming the flag, with
the estimate, instead of a process that grows until the machine kills it.

Each count option carries a ``max`` of the constants below (what a bench or a study needs, with
room), and the sizes whose memory grows as a product (frames x pixels, voxels) are estimated
with :func:`require_memory` against :func:`memory_budget_bytes`.
"""

from __future__ import annotations

import os

import typer

GIB = 1024 ** 3
MEMORY_BUDGET_BYTES = 8 * GIB        # at most this much for one command's arrays ...
MEMORY_BUDGET_FRACTION = 0.5         # ... and at most this fraction of the machine's memory
MAX_RUN_TIME_S = 3600.0              # run-control --max-time (the paper's runs take ~1 min)
MAX_PLAN_TIME_S = 3600.0             # plan --time-budget
MAX_MARKER_FRAMES = 10_000           # simulate markers --frames (averaged per marker)
MAX_CALIB_CYCLES = 1000              # simulate calib-data --n-cycles (5 by default)
MAX_CALIB_COMBINED = 1_000_000       # simulate calib-data --n-combined
MAX_OUTLIERS = 10_000                # simulate image-points --n-outliers
MAX_EVAL_WAYPOINTS = 10_000          # evaluate --n-waypoints
MAX_XRAY_FRAMES = 100_000            # simulate xray --n-frames (memory checked too)
MAX_TRAIN_FRAMES = 1_000_000         # train-tip --n-frames
MAX_VOXELS_PER_AXIS = 4096           # phantom --size


def memory_budget_bytes() -> int:
    """:data:`MEMORY_BUDGET_BYTES`, or less on a machine with little memory."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return MEMORY_BUDGET_BYTES
    return int(min(MEMORY_BUDGET_BYTES, MEMORY_BUDGET_FRACTION * total))


def require_memory(option: str, n_bytes: float, what: str) -> None:
    """Usage error naming ``option`` when ``n_bytes`` of ``what`` exceed the budget."""
    budget = memory_budget_bytes()
    if n_bytes > budget:
        raise typer.BadParameter(f"{what} would take about {n_bytes / GIB:,.1f} GiB, above the "
                                 f"{budget / GIB:.1f} GiB one command may use", param_hint=option)
