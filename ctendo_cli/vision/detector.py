"""One interface over the tip detectors: ``learned`` (the default), ``classic`` and ``plugin``.

:class:`TipDetector` normalises the frame (:func:`ctendo_cli.vision.preprocess.normalise_image`),
derives the scope's width in pixels from its diameter and the frame's pixel size
(:func:`ctendo_cli.vision.config.scope_width_px`), and asks the method. Frames are (H, W)
arrays of any real dtype, scope dark (``invert`` for bright); tips in full-resolution pixels
(u column, v row).
"""

from __future__ import annotations

import time

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.config import DetectConfig, load_detect_config, scope_width_px
from ctendo_cli.vision.preprocess import normalise_image
from ctendo_cli.vision.types import TipDetection

METHODS = ("learned", "classic", "plugin")


class TipDetector:
    """A detector of one method; ``pixel_mm`` (mm per pixel) overrides ``config.pixel_mm``."""

    def __init__(self, method: str | None = None, *, config: DetectConfig | None = None,
                 pixel_mm: float | None = None) -> None:
        self.config = config if config is not None else load_detect_config()
        self.method = method or self.config.method
        if self.method not in METHODS:
            raise CtendoError(f"unknown detection method {self.method!r} (choose {', '.join(METHODS)})")
        self.pixel_mm = float(pixel_mm if pixel_mm is not None else self.config.pixel_mm)
        if not (np.isfinite(self.pixel_mm) and self.pixel_mm > 0):
            raise CtendoError(f"pixel size must be a positive number of mm, got {self.pixel_mm}")
        self.width_px = scope_width_px(self.pixel_mm)
        self._impl = None
        if self.method == "learned":
            from ctendo_cli.vision.learned import LearnedDetector

            self._impl = LearnedDetector(self.config)
        elif self.method == "plugin":
            from ctendo_cli.vision.plugins import load_plugin

            self._impl = load_plugin(self.config.plugin, self.config.plugin_weights or None)

    def detect(self, image: np.ndarray, *, prior_uv: np.ndarray | None = None,
               pixel_mm: float | None = None) -> TipDetection:
        """The tip in one frame (H, W); ``pixel_mm`` this frame's pixel size where it has one."""
        t0 = time.perf_counter()
        width = self.width_px if pixel_mm is None else scope_width_px(pixel_mm)
        norm = normalise_image(image, invert=self.config.invert)
        if self.method == "learned":
            det = self._impl.detect(norm, width_px=width, prior_uv=prior_uv)
        elif self.method == "classic":
            from ctendo_cli.vision.classic import detect_classic

            det = detect_classic(norm, width_px=width, config=self.config.classic, prior_uv=prior_uv)
        else:
            from ctendo_cli.vision.classic import tip_from_mask

            det = tip_from_mask(norm, np.asarray(self._impl.segment(norm)), width_px=width,
                                config=self.config.classic)
        det.found = bool(det.found and det.confidence >= self.config.min_confidence)
        det.time_s = time.perf_counter() - t0
        return det


_DETECTORS: dict[str, TipDetector] = {}


def detect_tip(image: np.ndarray, *, method: str | None = None, prior_uv: np.ndarray | None = None,
               config: DetectConfig | None = None) -> TipDetection:
    """:meth:`TipDetector.detect` with a detector cached per method (the closed loop's call)."""
    if config is not None:
        return TipDetector(method, config=config).detect(image, prior_uv=prior_uv)
    key = method or ""
    if key not in _DETECTORS:
        _DETECTORS[key] = TipDetector(method)
    return _DETECTORS[key].detect(image, prior_uv=prior_uv)
