"""The tip detector's result (:class:`TipDetection`) and its step-1 interface, :class:`Segmenter`.

Images: (H, W) arrays, any numeric dtype; the scope is dark (``invert=True`` for bright).
Pixel coordinates are (u, v) = (column, row), full-resolution pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class TipDetection:
    """Result for one frame: ``uv`` (2,) px (NaN if not found), confidence in [0, 1], seconds."""

    found: bool
    uv: np.ndarray
    confidence: float
    time_s: float
    width_px: float = float("nan")
    axis: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # unit, toward the tip
    reason: str = ""
    # (K, 2) px: the places the method judged as the tip (heatmap: its coarse net's peaks), where
    # it has such; evaluation asks whether the truth was among them (detect_eval: candidate recall)
    candidates_uv: np.ndarray | None = None


@runtime_checkable
class Segmenter(Protocol):
    """Step 1 of the detector: the endoscope's pixels.

    ``segment`` takes a normalised frame (H, W) float32 in [0, 1], scope dark (a buffer the
    detector reuses for the next frame: copy it to keep it), and returns a
    mask (h, w) (bool, or float probabilities thresholded at 0.5) at the same or a reduced
    resolution with the same aspect ratio (``W / w`` is the scale). It may contain several
    components; the detector chooses with the shape prior.

    Optional: ``locate_tip(image, near_uv) -> ((2,) px, peak in [0, 1]) or None``, the
    segmenter's own tip near a path's end and how sure it is (the learned method's refiner,
    :mod:`ctendo_cli.vision.tip_refiner`), and
    ``last_tip_uv``, a whole-frame tip estimate; either is a hint that step 3 follows where its
    profile's tip lies farther than :data:`HINT_GUARD_PX` from it; and
    ``second_looks(image) -> [(segmenter, from_min), ...]``, the views of the raw frame that
    :meth:`TipDetector.detect` tries in turn where this one finds no tip or an unsure one
    (``from_min``: the frame normalised with ``normalise_image(..., from_min=True)``), with
    ``second_look_below``, the confidence below which a tip is unsure (default: the config's
    ``second_look_below``; 0: only where no tip is found); and
    ``find_tip(image[, prior_uv]) -> TipDetection``, for a segmenter that finds the tip itself
    (the ``heatmap`` and ``classic`` methods; ``prior_uv`` (2,) px, where its signature names
    it: the expected tip, a tracker's prediction): the detector then takes its answer and runs
    none of its own steps.
    """

    name: str

    def segment(self, image: np.ndarray) -> np.ndarray: ...
