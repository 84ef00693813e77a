"""Frame handling before and between the detector's steps: the robust stretch to [0, 1]
(:func:`normalise_image`, scope dark), how much of the frame it clips dark
(:func:`dark_clip_depth`), and the blurred frame the path steps sample (:func:`smooth_frame`).
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.errors import CtendoError


def normalise_image(image: np.ndarray, *, invert: bool = False, out: np.ndarray | None = None,
                    from_min: bool = False) -> np.ndarray:
    """(H, W) float32 in [0, 1] (robust 0.1-99.9 percentile stretch), scope dark.

    ``from_min``: stretch from the frame's minimum instead of its 0.1th percentile (with
    ``invert``, to its maximum: the scope's end of the range either way). In a frame that is
    mostly bright air the percentile lies above the dark rims of bone, so the scope over them
    and the rims all clip to black; from the minimum they stay apart (the skeleton method's
    second look, :meth:`ClassicSegmenter.second_looks`).

    ``out``: an (H, W) float32 array to write into (a detector reuses one per frame size:
    writing a fresh 1 MB array costs more than the arithmetic, in page faults; other dtypes are
    converted into it). Raises :class:`CtendoError` for images that are not 2-D, too small,
    non-finite or constant.
    """
    import cv2

    a = np.asarray(image)
    if a.ndim != 2:
        raise CtendoError(f"expected a 2-D image, got shape {a.shape}")
    if min(a.shape) < 32:
        raise CtendoError(f"image {a.shape[1]}x{a.shape[0]} is too small (at least 32x32)")
    if not np.issubdtype(a.dtype, np.number):
        raise CtendoError(f"image has non-numeric dtype {a.dtype}")
    if out is None or out.shape != a.shape or out.dtype != np.float32:
        out = np.empty(a.shape, dtype=np.float32)
    integer = np.issubdtype(a.dtype, np.integer)
    if a.dtype != np.float32:
        out[...] = a  # the float32 conversion goes into the output buffer, not a fresh copy
        a = out
    # Integers are always finite (also as float32); for floats min and max are two fast passes
    # that propagate NaN and show Inf (half the cost of one pairwise sum).
    if not integer and not (np.isfinite(a.min()) and np.isfinite(a.max())):
        raise CtendoError("image contains NaN or Inf")
    lo, hi = _stretch_limits(a)
    if hi - lo <= 1e-9 * max(abs(hi), 1.0):
        raise CtendoError("image is empty (constant)")
    if from_min and invert:
        hi = float(a.max())
    elif from_min:
        lo = float(a.min())
    # One scaled pass and the clip, with OpenCV's vector loops (60 % of numpy's three passes).
    scale = 1.0 / (hi - lo)
    cv2.addWeighted(a, scale, a, 0.0, -lo * scale, dst=out)
    cv2.min(out, 1.0, dst=out)
    cv2.max(out, 0.0, dst=out)
    if invert:
        np.subtract(np.float32(1.0), out, out=out)
    return out


def _stretch_limits(a: np.ndarray) -> tuple[float, float]:
    """The 0.1th and 99.9th percentiles of a 2-D array (every 4th pixel each way)."""
    sub = a[::4, ::4].ravel()
    k_lo, k_hi = int(0.001 * (sub.size - 1)), int(0.999 * (sub.size - 1))
    # Two single-order partitions: numpy's partition for two orders at once is ~5x slower.
    return float(np.partition(sub, k_lo)[k_lo]), float(np.partition(sub, k_hi)[k_hi])


def dark_clip_depth(image: np.ndarray, *, invert: bool = False) -> float:
    """How far the frame's (H, W) minimum lies below the low end of
    :func:`normalise_image`'s stretch, in units of the stretch's range (0: nothing is clipped
    dark; the stretch from the minimum then differs little). With ``invert`` (scope bright),
    how far its maximum lies above the high end."""
    a = np.asarray(image)  # any numeric dtype: no float copy of the frame for two order statistics
    lo, hi = _stretch_limits(a)
    beyond = float(a.max()) - hi if invert else lo - float(a.min())
    return beyond / max(hi - lo, 1e-12)


def smooth_frame(image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The frame (H, W) blurred with a Gaussian of sigma :data:`SMOOTH_SIGMA_PX`, the image the
    path steps sample (:func:`find_scope_end`, :func:`verify_scope_path`).

    The kernel is cut at 2.7 sigma (9 taps instead of OpenCV's default 13 for float images):
    the tails hold under 1 % of the weight and the full-frame blur is the largest single
    cost of those steps.
    """
    import cv2

    return cv2.GaussianBlur(image, (SMOOTH_TAPS, SMOOTH_TAPS), SMOOTH_SIGMA_PX, dst=out)


SMOOTH_SIGMA_PX, SMOOTH_TAPS = 1.5, 9
