"""What every tip detector returns, and the plug-in segmenter protocol.

Pixel coordinates are (u, v) = (column, row) in full-resolution pixels of the frame passed in;
the tip is the centre of the scope's distal end (the centre of the hemispherical end cap, or of
the flat distal face where ``configs/endoscope.toml: distal_face = "flat"``), the convention of
:mod:`ctendo_cli.phantom.xray`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class TipDetection:
    """One frame's answer.

    ``uv`` (2,) px, NaN when nothing tip-like was seen; ``found`` is ``confidence >=
    min_confidence``; ``confidence`` in [0, 1] is calibrated (the probability that the tip lies
    within 3 px, on the training generator's held-out frames); ``time_s`` the wall time;
    ``axis`` (2,) unit vector along the scope toward the tip (NaN where unknown); ``mask``
    (H, W) bool of the scope at full resolution where the method makes one (else None).
    """

    found: bool
    uv: np.ndarray
    confidence: float
    time_s: float
    axis: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    reason: str = ""
    mask: np.ndarray | None = None

    @staticmethod
    def none(reason: str, time_s: float = 0.0) -> "TipDetection":
        return TipDetection(False, np.full(2, np.nan), 0.0, time_s, reason=reason)


@runtime_checkable
class Segmenter(Protocol):
    """A plug-in segmenter (e.g. a prompt-driven foundation model, :mod:`.plugins`).

    ``segment(image)`` takes the normalised frame (H, W) float32 in [0, 1], scope dark, and
    returns the scope's mask (h, w), bool or probabilities, at the frame's or a reduced
    resolution with the same aspect ratio. The classic detector's path and end steps then
    find the tip on it (:func:`ctendo_cli.vision.classic.tip_from_mask`).
    """

    name: str

    def segment(self, image: np.ndarray) -> np.ndarray: ...
