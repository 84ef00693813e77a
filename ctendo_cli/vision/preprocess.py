"""Frame preprocessing shared by every detector: intensity normalisation and rescaling.

Frames come as (H, W) arrays of any numeric dtype, scope dark (``invert`` for bright). The
normalised frame is float32 in [0, 1]: a robust stretch between low and high percentiles, so
a few saturated or black pixels (collimator, labels) do not set the window.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.errors import CtendoError

STRETCH_PERCENTILES = (0.5, 99.5)  # the window of the stretch: ignores labels and dead pixels


def normalise_image(image: np.ndarray, *, invert: bool = False) -> np.ndarray:
    """(H, W) float32 in [0, 1], scope dark; a constant frame maps to 0.5 everywhere."""
    a = np.asarray(image)
    if a.ndim != 2:
        raise CtendoError(f"expected a 2-D image, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise CtendoError(f"expected a real numeric image, got dtype {a.dtype}")
    f = a.astype(np.float32, copy=True)
    bad = ~np.isfinite(f)
    if bad.all():
        raise CtendoError("the image has no finite pixel")
    if bad.any():
        f[bad] = np.median(f[~bad])
    # Percentiles of a strided sample: the same window at a fraction of the cost.
    step = max(1, int(np.sqrt(f.size / 65536)))
    lo, hi = np.percentile(f[::step, ::step], STRETCH_PERCENTILES)
    if not hi > lo:
        return np.full(f.shape, 0.5, np.float32)
    f -= lo
    f *= 1.0 / (hi - lo)
    np.clip(f, 0.0, 1.0, out=f)
    if invert:
        np.subtract(1.0, f, out=f)
    return f


def rescale(image: np.ndarray, factor: float) -> np.ndarray:
    """``image`` resized by ``factor`` (< 1 shrinks; area averaging, so a thin scope keeps its
    contrast spread rather than aliasing away)."""
    import cv2

    h, w = image.shape
    size = (max(int(round(w * factor)), 1), max(int(round(h * factor)), 1))
    if size == (w, h):
        return image
    interp = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
    return cv2.resize(image, size, interpolation=interp)


def to_full_px(uv_small: np.ndarray, factor: float) -> np.ndarray:
    """Pixel centres of a frame rescaled by ``factor`` back to the full frame's pixels."""
    return (np.asarray(uv_small, dtype=float) + 0.5) / factor - 0.5


def to_small_px(uv_full: np.ndarray, factor: float) -> np.ndarray:
    """Inverse of :func:`to_full_px`."""
    return (np.asarray(uv_full, dtype=float) + 0.5) * factor - 0.5
