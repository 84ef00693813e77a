"""The nostril: where the cavity opens at the skin on the chosen side, moved inside.

``segment-ct`` records each opening of the cavity to the air outside the body (its centre,
outward direction and cross-section, :func:`ctendo_cli.segmentation.airway._openings`). The
nostril landmark is ``depth`` mm inside the opening along its inward direction: where the
vestibule holds the scope, as the paper's bench (and the phantom) place it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.landmarks.config import Side


def lateral_sign(side: Side) -> float:
    """+1 for the patient's left (LPS +x points to it), -1 for the right."""
    return 1.0 if side == "left" else -1.0


def choose_opening(openings: list[dict[str, Any]], side: Side, *, min_area_mm2: float) -> dict[str, Any]:
    """The nostril's opening on ``side`` among a cavity's ``openings``.

    With two or more nostril-sized openings the one farthest toward ``side`` (LPS x) is
    taken; with one, that one (whether it is on ``side`` is decided by where the sinus lies,
    :mod:`ctendo_cli.landmarks.sinus`).
    """
    big = [o for o in openings if float(o["area_mm2"]) >= min_area_mm2]
    if not big:
        sizes = ", ".join(f"{float(o['area_mm2']):.0f}" for o in openings) or "none"
        raise CtendoError("no nostril: the cavity has no opening at the body surface of at least "
                          f"{min_area_mm2:g} mm^2 (openings found: {sizes} mm^2); was the CT "
                          "segmented from the nostril (segment-ct), and does it include the nose?")
    s = lateral_sign(side)
    return max(big, key=lambda o: s * float(o["centre_lps"][0]))


def nostril_point(opening: dict[str, Any], depth_mm: float) -> np.ndarray:
    """(3,) CT-LPS mm: ``depth_mm`` inside ``opening`` along its inward direction."""
    centre = np.asarray(opening["centre_lps"], float)
    outward = np.asarray(opening["outward_lps"], float)
    return centre - depth_mm * outward
