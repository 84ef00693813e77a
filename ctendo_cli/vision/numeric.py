"""Small numeric helpers of the detector's steps: polyline geometry, bilinear sampling and
order statistics, each giving numpy's values without its per-call overhead (paths are short
and measured many times per frame)."""

from __future__ import annotations

import math

import numpy as np


def _tangents(pts: np.ndarray) -> np.ndarray:
    """``np.gradient(pts, axis=0)`` of a polyline (M, 2), M >= 2 (the same values: central
    differences inside, one-sided at the ends), without its overhead."""
    g = np.empty_like(pts, dtype=float)
    g[1:-1] = (pts[2:] - pts[:-2]) / 2.0
    g[0] = pts[1] - pts[0]
    g[-1] = pts[-1] - pts[-2]
    return g


def _running_median(x: np.ndarray, win: int) -> np.ndarray:
    """Medians (N - win + 1,) of every ``win`` consecutive values of ``x`` (N,) (``np.median``
    of the sliding windows, the same values, by one sort)."""
    x = np.ascontiguousarray(x)
    # as_strided: sliding_window_view's argument checks cost more than these short sorts.
    view = np.lib.stride_tricks.as_strided(x, (len(x) - win + 1, win), (x.strides[0],) * 2,
                                           writeable=False)
    w = np.sort(view, axis=1)
    k = win // 2
    return w[:, k] if win % 2 else 0.5 * (w[:, k - 1] + w[:, k])


def _segment_lengths(pts: np.ndarray) -> np.ndarray:
    """Segment lengths (M - 1,) of a polyline (M, 2): the values of
    ``np.linalg.norm(np.diff(pts, axis=0), axis=1)`` (the same sum of squares and square root,
    so bit for bit), without its overhead (paths are short and measured often)."""
    du, dv = pts[1:, 0] - pts[:-1, 0], pts[1:, 1] - pts[:-1, 1]
    return np.sqrt(du * du + dv * dv)


def _norm2(d: np.ndarray) -> float:
    """Length of a 2-vector (``np.linalg.norm``, whose overhead is 10x the arithmetic)."""
    return math.hypot(float(d[0]), float(d[1]))


def _row_norms(pts: np.ndarray) -> np.ndarray:
    """Lengths (M, 1) of the rows of (M, 2): ``np.linalg.norm(pts, axis=1, keepdims=True)``'s
    values, without its overhead."""
    return np.sqrt((pts * pts).sum(axis=1, keepdims=True))


def _resample_polyline(pts: np.ndarray, step: float) -> np.ndarray:
    """The polyline (M, 2) resampled every ``step`` px of arc length."""
    seg = _segment_lengths(pts)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < 2 * step:
        return pts
    t = np.arange(0.0, cum[-1] + 1e-9, step)
    return np.column_stack([np.interp(t, cum, pts[:, 0]), np.interp(t, cum, pts[:, 1])])


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples (float64, the shape of ``u``) of img (H, W) at (u, v) px, edge-clamped."""
    import cv2

    u, v = np.asarray(u, dtype=np.float32), np.asarray(v, dtype=np.float32)
    shape = u.shape
    if u.size == 0:
        return np.zeros(shape)  # remap rejects an empty map
    if u.ndim != 2:
        u, v = u.reshape(1, -1), v.reshape(1, -1)
    # OpenCV's remap interpolates float32 images with float weights (within 2e-5 of the textbook
    # formula in float64) at a quarter of numpy's cost for the few hundred samples of a call,
    # which the path steps make ~15 times per frame.
    out = cv2.remap(img, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(shape).astype(np.float64)


def _percentile(x: np.ndarray, q: float) -> float:
    """``np.percentile(x, q)`` (linear interpolation) of a short 1-D array, without its
    overhead."""
    a = np.sort(np.asarray(x, dtype=float).ravel())
    pos = (len(a) - 1) * q / 100.0
    i = int(np.floor(pos))
    j = min(i + 1, len(a) - 1)
    return float(a[i] + (a[j] - a[i]) * (pos - i))


def _median(x) -> float:
    """``np.median`` of a 1-D array or list (the same value), without its overhead: the
    detector takes medians of many small arrays per frame."""
    a = np.asarray(x)
    if a.dtype != np.float32:  # float32 stays: the same order statistics, selected faster
        a = a.astype(float)
    a = a.ravel()
    n = a.size
    if n == 0:
        return float("nan")
    k = n // 2
    part = np.sort(a) if n <= 256 else np.partition(a, [k - 1, k] if n % 2 == 0 else k)
    # The mean of the middle two in float64, as for float64 input (float32 values are exact).
    return float(part[k]) if n % 2 else 0.5 * (float(part[k - 1]) + float(part[k]))


def _unit(v: np.ndarray) -> np.ndarray:
    """``v`` (2,) scaled to length 1 (a zero vector stays zero)."""
    return v / max(_norm2(v), 1e-9)


def bounded_scale(shape: tuple[int, int], scale: float, max_px: float | None) -> float:
    """``scale`` (analysis px per frame px), lowered where a frame of ``shape`` (H, W) would
    give more than ``max_px`` squared analysis pixels (None or 0: unbounded). An analysis at a
    set number of px per scope width costs the frame's area in scope widths, which a large
    pixel size (0.8 mm/px: the scope 3.75 px) or a large detector makes several times the
    usual; the bound is the time budget's."""
    if max_px:
        scale = min(scale, float(max_px) / math.sqrt(shape[0] * shape[1]))
    return scale


def sigmoid(x):
    """The logistic function of logits (a float or an array), without overflow."""
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def tube_fwhm_px(r_px: float) -> float:
    """The projected width at half thickness of an unblurred tube of radius ``r_px`` (its chord
    is half the diameter at sqrt(3)/2 r from the axis): the width a cross-section measures."""
    return 2.0 * 0.866 * r_px


def peak_centroid(heat: np.ndarray, half: int = 2, at: tuple[int, int] | None = None
                  ) -> tuple[np.ndarray, float]:
    """``((u, v) px of ``heat``, peak value)``: the heat map's (h, w) maximum (``at``: the one
    at ``(v, u)``, e.g. a local one) refined by the heat-weighted centre of the ``2 half + 1``
    square window around it (cut at the map's border)."""
    v, u = at if at is not None else np.unravel_index(int(np.argmax(heat)), heat.shape)
    v0, v1 = max(v - half, 0), min(v + half + 1, heat.shape[0])
    u0, u1 = max(u - half, 0), min(u + half + 1, heat.shape[1])
    win = heat[v0:v1, u0:u1].astype(np.float64)
    yy, xx = np.mgrid[v0:v1, u0:u1]
    s = max(float(win.sum()), 1e-12)
    return np.array([(win * xx).sum() / s, (win * yy).sum() / s]), float(heat[v, u])
