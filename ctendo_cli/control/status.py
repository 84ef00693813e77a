"""Per-tick status codes written to ``run.npz`` (int8) with their names in ``run.json``."""

from __future__ import annotations

from enum import IntEnum


class Status(IntEnum):
    """What the loop did in one tick (one code per tick; events outrank the steady state)."""

    OK = 0                      # moving on a recent image measurement
    PREDICTED = 1               # images missing: tip predicted from the kinematics since the last one
    SLOWED = 2                  # images missing for long: moving at reduced speed
    HOLD_NO_MEASUREMENT = 3     # images missing for longer: holding still
    HOLD_SOLVER_FAILED = 4      # the QP failed: holding still (zero velocity)
    GATED_OUTLIER = 5           # an image measurement failed the innovation gate and was dropped
    FROZEN_FRAME = 6            # a frame repeated the previous image exactly and was dropped
    STALE_FRAME = 7             # a frame arrived too late to use and was dropped
    NO_DETECTION = 8            # a frame arrived but the tip was not found in it
    JOINT_STUCK = 9             # a joint stopped following its command: it is locked in the QP
    KINEMATIC = 10              # open loop on the model alone (--feedback kinematic)
    REACHED = 11                # the target is reached; the loop ends
    STOPPED_WATCHDOG = 12       # the plant stopped (watchdog, link loss, invalid message)
    STOPPED_NO_MEASUREMENT = 13  # gave up: no usable image for too long
    STOPPED_SOLVER = 14         # gave up: the QP failed too many ticks in a row
    STOPPED_TIMEOUT = 15        # --max-time elapsed before the target was reached


STATUS_NAMES: dict[int, str] = {int(s): s.name.lower() for s in Status}
