"""Perception step of the loop: find the tip in a frame and map it to the plane gamma_p.

``detect_tip`` (``ctendo_cli.vision.detector``) on the image, then the calibrated image map K
(``ctendo_cli.calibration.image_map``) from pixels to the plane (phantom frame, mm). The
supervisor turns plane coordinates into the base frame and gates them.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.devices import ImageFrame
from ctendo_cli.control.supervisor import Measurement, image_digest


class TipPerception:
    """Detect the tip in frames and map it through the image map.

    Parameters
    ----------
    image_map
        Object with ``to_plane(uv (N, 2)) -> (N, 2) mm`` and ``to_image(xy) -> uv``.
    method
        Detector method passed to ``detect_tip`` (default: ``configs/detect.toml``'s ``method``).
    detect
        The detector (default ``ctendo_cli.vision.detector.detect_tip``); injectable for tests.
    roi_px, roi_trigger_px
        When the whole-frame detection is missing or farther than ``roi_trigger_px`` from
        the predicted tip, detect again in a ``roi_px`` square around the prediction (0: off)
        and keep the answer nearer the prediction.
    """

    def __init__(self, image_map, *, method: str | None = None, detect=None, roi_px: int = 128,
                 roi_trigger_px: float = 12.0):
        if detect is None:
            from ctendo_cli.vision.detector import detect_tip as detect
        self.image_map = image_map
        if method is None:  # the detect-tip default, configs/detect.toml's method
            from ctendo_cli.vision.config import load_detect_config

            method = load_detect_config().method
        self.method = method
        self._detect = detect
        self.detect_times_s: list[float] = []
        self.roi_px = int(roi_px)
        self.roi_trigger_px = float(roi_trigger_px)
        self.roi_used = 0

    def _roi(self, image: np.ndarray, center_uv: np.ndarray):
        """((u0, v0), crop) of a ``roi_px`` square window around ``center_uv`` inside the image."""
        h, w = image.shape[:2]
        n = self.roi_px
        if n > min(h, w):
            return None
        u0 = int(np.clip(round(center_uv[0] - n / 2), 0, w - n))
        v0 = int(np.clip(round(center_uv[1] - n / 2), 0, h - n))
        return (u0, v0), np.ascontiguousarray(image[v0:v0 + n, u0:u0 + n])

    def measure(self, frame: ImageFrame, *, prior_plane_xy: np.ndarray | None = None) -> Measurement:
        """Measurement of one frame; ``prior_plane_xy`` (2,) is where the tip is expected."""
        prior_uv = None
        if prior_plane_xy is not None:
            prior_uv = np.asarray(self.image_map.to_image(np.atleast_2d(prior_plane_xy)))[0]
        det = self._detect(frame.image, method=self.method, prior_uv=prior_uv)
        dt = float(getattr(det, "time_s", 0.0))
        if prior_uv is not None and self.roi_px > 0 and np.all(np.isfinite(prior_uv)) and (
                not det.found or np.linalg.norm(np.asarray(det.uv) - prior_uv) > self.roi_trigger_px):
            # Fallback: the whole frame gave no tip near the prediction (another structure
            # won, e.g. a bone edge): look again in a window around the prediction. The
            # supervisor still gates the answer.
            roi = self._roi(frame.image, prior_uv)
            if roi is not None:
                (u0, v0), crop = roi
                d2 = self._detect(crop, method=self.method, prior_uv=prior_uv - [u0, v0])
                dt += float(getattr(d2, "time_s", 0.0))
                if d2.found and np.all(np.isfinite(d2.uv)):
                    uv2 = np.asarray(d2.uv, dtype=float) + [u0, v0]
                    if not det.found or np.linalg.norm(uv2 - prior_uv) < np.linalg.norm(
                            np.asarray(det.uv) - prior_uv):
                        d2.uv = uv2
                        det = d2
                        self.roi_used += 1
        self.detect_times_s.append(dt)
        digest = image_digest(frame.image)
        if not det.found or not np.all(np.isfinite(det.uv)):
            return Measurement(frame.t_acquired_s, False, None, None, digest,
                               float(det.confidence), dt)
        uv = np.asarray(det.uv, dtype=float)
        xy = np.asarray(self.image_map.to_plane(uv[None]))[0]
        return Measurement(frame.t_acquired_s, True, xy, uv, digest, float(det.confidence), dt)
