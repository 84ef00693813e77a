"""Overlays for a person to check a detection: the frame, the scope's mask, the tip, its axis.

Each overlay is named after its source frame (:func:`overlay_name`).
"""

from __future__ import annotations

import re

import numpy as np

from ctendo_cli.vision.preprocess import normalise_image
from ctendo_cli.vision.types import TipDetection


def overlay_name(source: str) -> str:
    """A file name for the overlay of frame ``source`` (e.g. ``frames.npz[3]`` ->
    ``frames.npz_3.png``): the source with anything but letters, digits, ``._-`` replaced."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", source).strip("_") + ".png"


def overlay(image: np.ndarray, det: TipDetection, *, invert: bool = False,
            tracked: tuple | None = None) -> np.ndarray:
    """BGR uint8 overlay (H, W, 3): the frame, the mask tinted blue where the method made one,
    the tip (green cross; red if not found) with its axis, the tracked position (yellow
    circle) in video mode, and the confidence."""
    import cv2

    g = (normalise_image(image, invert=invert) * 255).astype(np.uint8)
    vis = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    if det.mask is not None and det.mask.shape == g.shape:
        vis[det.mask] = (0.6 * vis[det.mask] + 0.4 * np.array([255, 120, 0])).astype(np.uint8)
    if np.all(np.isfinite(det.uv)):
        col = (0, 200, 0) if det.found else (0, 0, 255)
        c = tuple(int(round(x * 16)) for x in det.uv)
        cv2.drawMarker(vis, (c[0] >> 4, c[1] >> 4), col, cv2.MARKER_CROSS, 14, 1)
        if np.all(np.isfinite(det.axis)):
            p1 = det.uv - 25 * det.axis
            cv2.line(vis, c, tuple(int(round(x * 16)) for x in p1), col, 1, cv2.LINE_AA, shift=4)
    if tracked is not None and tracked[0] is not None:
        cv2.circle(vis, (int(round(tracked[0])), int(round(tracked[1]))), 8, (0, 220, 220), 1)
    cv2.putText(vis, f"conf {det.confidence:.2f}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (255, 255, 255), 1, cv2.LINE_AA)
    return vis
