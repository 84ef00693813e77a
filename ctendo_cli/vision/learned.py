"""The learned tip detector (the default): two passes of one network, a heat-map tip, a
calibrated confidence.

1. **Coarse pass**: the whole normalised frame, rescaled so the scope is ``coarse_scope_px``
   wide (its long side at most ``coarse_max_px``), through :func:`ctendo_cli.vision.net.build_tipnet`;
   the heat map's peak is the coarse tip.
2. **Fine pass**: a ``fine_crop_px`` square around the coarse tip, sampled so the scope is
   ``fine_scope_px`` wide; its heat-map peak, located to sub-pixel by a parabola through the
   log heat of its 3 x 3 neighbourhood, is the tip.
3. **Confidence**: a logistic map of both peaks (and of how far the fine tip moved from the
   coarse one, in scope widths), fitted after training on held-out generated frames to the
   probability that the tip lies within 3 px (:func:`ctendo_cli.vision.train.calibrate`);
   "found" is ``confidence >= min_confidence``. Frames without a scope have no peak.

The cost is two forward passes whatever the frame holds: no cascade on hard frames.
Pixel coordinates (u column, v row), pixel centres at integers.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ctendo_cli.vision.config import DetectConfig
from ctendo_cli.vision.net import STRIDE, load_onnx
from ctendo_cli.vision.preprocess import rescale, to_full_px
from ctendo_cli.vision.types import TipDetection

# Default confidence map (logistic coefficients on logit(coarse peak), logit(fine peak), fine
# shift in widths, intercept) for weights whose meta lacks one.
DEFAULT_CALIBRATION = (0.5, 1.0, -1.0, 0.0)
NO_PEAK = 0.02  # below this coarse peak there is nothing tip-like: the fine pass is skipped
CANDIDATES = 5                # coarse heat-map peaks weighed by their endness
ENDNESS_RADIUS_WIDTHS = 1.5   # the circle endness samples the mask on, in scope widths from the peak
ENDNESS_GAIN = 1.0            # a peak's heat counts up to (1 + this) times at a clear end


def coarse_factor(shape: tuple[int, int], width_px: float, config: DetectConfig) -> float:
    """Scale of the coarse pass: the scope ``coarse_scope_px`` wide, long side capped."""
    return min(config.coarse_scope_px / width_px, config.coarse_max_px / max(shape))


def pad_to_stride(x: np.ndarray) -> np.ndarray:
    """(h, w) padded at the bottom/right by edge replication to multiples of the net's stride."""
    h, w = x.shape
    ph, pw = -h % STRIDE, -w % STRIDE
    return np.pad(x, ((0, ph), (0, pw)), mode="edge") if ph or pw else x


def fine_crop(image: np.ndarray, centre_uv: np.ndarray, factor: float, size: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """``(crop (size, size) float32, crop_from_full (2, 3))``: the frame sampled at ``factor``
    crop pixels per frame pixel, ``centre_uv`` at the crop's centre; edges replicated.

    Below 0.75 the frame is blurred first (sigma 0.4 / factor) so the sampling does not alias.
    """
    import cv2

    src = image
    if factor < 0.75:
        src = cv2.GaussianBlur(image, (0, 0), 0.4 / factor)
    c = (size - 1) / 2.0
    m = np.array([[factor, 0.0, c - factor * centre_uv[0]], [0.0, factor, c - factor * centre_uv[1]]])
    crop = cv2.warpAffine(src, m, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return crop, m


def peak_subpixel(heat: np.ndarray) -> tuple[np.ndarray, float]:
    """``((u, v) px, peak value)`` of a heat map (h, w) in [0, 1]: the maximum, refined by a
    parabola through the log of its 3 x 3 neighbourhood along each axis (exact for a Gaussian)."""
    v, u = np.unravel_index(int(np.argmax(heat)), heat.shape)
    peak = float(heat[v, u])
    out = np.array([u, v], dtype=float)
    for axis, (i, n) in enumerate(((u, heat.shape[1]), (v, heat.shape[0]))):
        if 0 < i < n - 1:
            a, b, c = ((heat[v, i - 1], heat[v, i], heat[v, i + 1]) if axis == 0 else
                       (heat[i - 1, u], heat[i, u], heat[i + 1, u]))
            la, lb, lc = (math.log(max(float(x), 1e-6)) for x in (a, b, c))
            den = la - 2 * lb + lc
            if den < 0:
                out[axis] += float(np.clip(0.5 * (la - lc) / den, -0.5, 0.5))
    return out, peak


def peak_candidates(heat: np.ndarray, k: int) -> list[tuple[int, int]]:
    """The ``k`` highest local maxima (u, v) of a heat map (3 x 3 neighbourhoods)."""
    import cv2

    local = heat >= cv2.dilate(heat, np.ones((3, 3), np.uint8))
    vs, us = np.nonzero(local & (heat > NO_PEAK))
    order = np.argsort(heat[vs, us])[::-1][:k]
    return [(int(us[i]), int(vs[i])) for i in order]


def endness(mask: np.ndarray, uv: tuple[int, int], radius_px: float) -> float:
    """How much ``uv`` is the end of the scope's mask rather than a point along it, in [0, 1].

    The mask (h, w) probabilities are sampled on a circle of ``radius_px`` around ``uv``: at
    the end of a tube they lie in one direction only (the shaft), along it in two opposite ones
    (a ring crossing the shaft makes a tip-like place there). 1 - (mask in the half-turn
    opposite the strongest direction) / (mask in the strongest half-turn).
    """
    n = 32
    a = np.arange(n) * (2 * np.pi / n)
    u = np.clip(np.round(uv[0] + radius_px * np.cos(a)).astype(int), 0, mask.shape[1] - 1)
    v = np.clip(np.round(uv[1] + radius_px * np.sin(a)).astype(int), 0, mask.shape[0] - 1)
    p = mask[v, u]
    q = np.convolve(np.concatenate([p[-4:], p, p[:4]]), np.ones(9) / 9, mode="valid")
    i = int(np.argmax(q))
    main, opposite = q[i], q[(i + n // 2) % n]
    return float(np.clip(1.0 - opposite / main, 0.0, 1.0)) if main > 1e-3 else 0.0


def _logit(p: float) -> float:
    p = min(max(p, 1e-4), 1 - 1e-4)
    return math.log(p / (1 - p))


def confidence(peak_coarse: float, peak_fine: float, shift_widths: float, coef) -> float:
    """The calibrated probability that the tip is within 3 px (see the module docstring)."""
    a, b, c, d = coef
    z = a * _logit(peak_coarse) + b * _logit(peak_fine) + c * shift_widths + d
    return 1.0 / (1.0 + math.exp(-max(min(z, 30.0), -30.0)))


class LearnedDetector:
    """The two-pass heat-map detector with the ONNX weights of ``config.learned_weights``
    (empty: the shipped ``vision/weights/tipnet.onnx``), run by ONNX Runtime on one thread
    (about three times faster than torch for this network on a CPU core)."""

    name = "learned"

    def __init__(self, config: DetectConfig) -> None:
        self.config = config
        self.session, self.meta = load_onnx(config.learned_weights or None)
        self.calibration = tuple(self.meta.get("calibration", DEFAULT_CALIBRATION))

    def forward(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mask prob, heat prob)`` (h, w) of one input (h, w) float32 (padded to the stride)."""
        h, w = x.shape
        inp = np.ascontiguousarray(pad_to_stride(x), dtype=np.float32)[None, None]
        logits = self.session.run(None, {"frame": inp})[0][0, :, :h, :w]
        y = 1.0 / (1.0 + np.exp(-np.clip(logits, -30, 30)))
        return y[0], y[1]

    def detect(self, image: np.ndarray, *, width_px: float, prior_uv: np.ndarray | None = None
               ) -> TipDetection:
        """The tip in a normalised frame (H, W) float32 in [0, 1], scope dark, whose scope is
        ``width_px`` wide. ``prior_uv`` is not used: the heat map's global peak decides."""
        t0 = time.perf_counter()
        cfg = self.config
        fc = coarse_factor(image.shape, width_px, cfg)
        mask_c, heat_c = self.forward(rescale(image, fc))
        cands = peak_candidates(heat_c, CANDIDATES)
        if not cands:
            return TipDetection.none("no tip-like structure in the frame", time.perf_counter() - t0)
        # Among the heat map's peaks, prefer one at an end of the mask (see :func:`endness`).
        r_end = ENDNESS_RADIUS_WIDTHS * cfg.coarse_scope_px
        best = max(cands, key=lambda c: heat_c[c[1], c[0]] * (1.0 + ENDNESS_GAIN * endness(mask_c, c, r_end)))
        win = heat_c[max(best[1] - 1, 0):best[1] + 2, max(best[0] - 1, 0):best[0] + 2]
        uv_c_small, peak_c = peak_subpixel(win)
        uv_c_small = uv_c_small + [max(best[0] - 1, 0), max(best[1] - 1, 0)]
        uv_c = to_full_px(uv_c_small, fc)
        ff = cfg.fine_scope_px / width_px
        crop, m = fine_crop(image, uv_c, ff, cfg.fine_crop_px)
        mask_f, heat_f = self.forward(crop)
        uv_f_crop, peak_f = peak_subpixel(heat_f)
        uv = (uv_f_crop - m[:, 2]) / ff
        shift = float(np.linalg.norm(uv - uv_c)) / width_px
        conf = confidence(peak_c, peak_f, shift, self.calibration)
        axis = _axis_from_mask(mask_f, uv_f_crop, cfg.fine_scope_px)
        found = conf >= cfg.min_confidence
        return TipDetection(found, uv, conf, time.perf_counter() - t0, axis=axis,
                            reason="" if found else f"unsure tip (confidence {conf:.2f})",
                            mask=None)


def _axis_from_mask(mask: np.ndarray, tip: np.ndarray, width_px: float) -> np.ndarray:
    """Unit vector toward the tip from the mask's centroid within four widths of it (NaN if
    the mask is empty there)."""
    vs, us = np.nonzero(mask > 0.5)
    if len(us) == 0:
        return np.full(2, np.nan)
    d = np.hypot(us - tip[0], vs - tip[1])
    near = d < 4 * width_px
    if near.sum() < 3:
        return np.full(2, np.nan)
    v = tip - np.array([us[near].mean(), vs[near].mean()])
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-6 else np.full(2, np.nan)
