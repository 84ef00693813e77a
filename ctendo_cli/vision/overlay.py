"""A frame with its detected (and tracked) tip drawn on it, for inspection (:func:`overlay`)."""

from __future__ import annotations

import numpy as np

from ctendo_cli.vision.config import DetectConfig, load_detect_config
from ctendo_cli.vision.preprocess import normalise_image
from ctendo_cli.vision.types import TipDetection


def overlay(image: np.ndarray, det: TipDetection, *, config: DetectConfig | None = None,
            tracked: tuple | None = None) -> np.ndarray:
    """BGR uint8 overlay (H, W, 3): the frame, the detected tip (green cross; red if not found)
    with its axis, and the tracked position (yellow circle) in video mode."""
    import cv2

    cfg = config if config is not None else load_detect_config()
    g = (normalise_image(image, invert=cfg.invert) * 255).astype(np.uint8)
    vis = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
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
