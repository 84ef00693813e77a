"""Perception step of the loop: find the tip in a frame and map it to the plane gamma_p.

``detect_tip`` (``ctendo_cli.vision.detect``) on the image, then the calibrated image map K
(``ctendo_cli.calibration.image_map``) from pixels to the plane (phantom frame, mm). The
supervisor turns plane coordinates into the base frame and gates them.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.control.protocols import ImageFrame
from ctendo_cli.control.supervisor import Measurement, image_digest


class TipPerception:
    """Detect the tip in frames and map it through the image map.

    Parameters
    ----------
    image_map
        Object with ``to_plane(uv (N, 2)) -> (N, 2) mm`` and ``to_image(xy) -> uv``.
    method
        Detector method passed to ``detect_tip``.
    detect
        The detector (default ``ctendo_cli.vision.detect.detect_tip``); injectable for tests.
    """

    def __init__(self, image_map, *, method: str = "classic", detect=None):
        if detect is None:
            from ctendo_cli.vision.detect import detect_tip as detect
        self.image_map = image_map
        self.method = method
        self._detect = detect
        self.detect_times_s: list[float] = []

    def measure(self, frame: ImageFrame, *, prior_plane_xy: np.ndarray | None = None) -> Measurement:
        """Measurement of one frame; ``prior_plane_xy`` (2,) is where the tip is expected."""
        prior_uv = None
        if prior_plane_xy is not None:
            prior_uv = np.asarray(self.image_map.to_image(np.atleast_2d(prior_plane_xy)))[0]
        det = self._detect(frame.image, method=self.method, prior_uv=prior_uv)
        dt = float(getattr(det, "time_s", 0.0))
        self.detect_times_s.append(dt)
        digest = image_digest(frame.image)
        if not det.found or not np.all(np.isfinite(det.uv)):
            return Measurement(frame.t_acquired_s, False, None, None, digest,
                               float(det.confidence), dt)
        uv = np.asarray(det.uv, dtype=float)
        xy = np.asarray(self.image_map.to_plane(uv[None]))[0]
        return Measurement(frame.t_acquired_s, True, xy, uv, digest, float(det.confidence), dt)
