"""Step 1 of the ``skeleton`` method (the paper's steps with a classic segmenter): a dark-line
(ridge) filter with hysteresis at reduced scale.

:class:`ClassicSegmenter` thresholds :func:`bar_response` (a dark-bar detector at the scope's
width) in units of the local noise (:func:`_block_noise`), keeps components seeded by strong
pixels, and offers the detector second looks at the frame (stretched from its minimum,
smoothed more) where it finds no tip or an unsure one.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.vision.config import DetectConfig, load_detect_config
from ctendo_cli.vision.preprocess import dark_clip_depth
from ctendo_cli.vision.ridge import bar_response, local_noise


class ClassicSegmenter:
    """Dark-line (ridge) filter: largest Hessian eigenvalue at one scale, with hysteresis.

    Runs at ``1/scale`` resolution (the 3 mm scope is ~7 px wide at 0.42 mm/px, ~3.5 px at
    half resolution, which the filter resolves) and returns the mask there. The thresholds are
    in units of the response's robust noise level (its median absolute value), so they adapt
    to noise and contrast.
    """

    name = "skeleton"
    core_fraction = 0.35

    def __init__(self, config: DetectConfig | None = None) -> None:
        self.config = config if config is not None else load_detect_config()
        self.last_response: np.ndarray | None = None
        self.last_blurred: np.ndarray | None = None
        self._smoother: list[ClassicSegmenter] | None = None  # second_looks' smoother filters

    def segment(self, image: np.ndarray) -> np.ndarray:
        import cv2

        cfg = self.config
        s = max(int(cfg.classic_scale), 1)
        h, w = image.shape
        small = cv2.resize(image, (w // s, h // s), interpolation=cv2.INTER_AREA) if s > 1 else image
        blur1 = cv2.GaussianBlur(small, (0, 0), 1.0)
        g = blur1 if cfg.ridge_sigma_px == 1.0 else cv2.GaussianBlur(small, (0, 0), cfg.ridge_sigma_px)
        # The detector's shape prior reads the frame at the mask's resolution, blurred (sigma 1).
        self.last_blurred = blur1
        resp = bar_response(g, self.bar_offset_px)
        # Noise per 32 x 32 block (quantum noise varies with attenuation): MAD of the
        # high-pass of the unsmoothed image, scaled to the smoothed response.
        noise = local_noise(small, blur1, 32)
        noise *= 0.6 / max(cfg.ridge_sigma_px, 0.5)
        floor = 0.015
        thr = np.multiply(noise, cfg.ridge_low)
        low = resp > np.maximum(thr, floor, out=thr)
        self.last_response = resp
        # BBDT gives the same labels as the default (Spaghetti: both scan 2 x 2 blocks in raster
        # order) at half the cost when statistics are wanted.
        n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
            low.view(np.uint8), 8, cv2.CV_32S, cv2.CCL_BBDT)
        if n <= 1:
            return np.zeros_like(low, dtype=bool)
        # From here only the weak (low) pixels are read, a few per cent of the frame, as flat
        # lists (full-resolution lookups cost more than the work). The strong (seed) pixels are
        # among them: with noise > 0 their threshold is at least the weak one.
        idx = np.flatnonzero(low)
        lab, val = labels.ravel()[idx], resp.ravel()[idx]
        high = val > np.maximum(cfg.ridge_high * noise.ravel()[idx], 2 * floor)
        seeded = np.bincount(lab[high], minlength=n) > 0
        seeded[0] = False
        # Drop specks early: the scope's component is long.
        extent = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
        seeded &= extent * s >= 0.5 * cfg.min_length_px
        keep = seeded[lab]
        # Second pass per component: keep what is at least half as strong as the component's
        # strong core. The scope's contrast is constant along it (log domain), so this cuts
        # weaker lines (bone walls, the skin) that touch it without breaking the scope.
        sel = high & keep
        if sel.any():
            keep &= val >= self.core_fraction * _label_medians(lab[sel], val[sel], n)[lab]
        mask = np.zeros(low.size, dtype=bool)
        mask[idx[keep]] = True
        return mask.reshape(low.shape)

    def second_looks(self, image: np.ndarray) -> list[tuple["ClassicSegmenter", bool]]:
        """The views :meth:`TipDetector.detect` tries, in turn, where this one finds no tip in
        the frame ``image`` (raw, (H, W)) or an unsure one:

        - the same filter on the frame stretched from its minimum, where that lies at least
          ``second_look_min_clip`` of the stretch's range below its low end
          (:func:`dark_clip_depth`): the rims that the percentile stretch clips to the scope's
          black stay apart;
        - the filter smoothed more (``ridge_sigma_px`` from ``second_look_sigmas_px``, in turn):
          a faint or noisy shaft holds together, a crossing wire or a thin rim weakens.

        None where ``second_look_below`` is 0.
        """
        cfg = self.config
        if cfg.second_look_below <= 0:
            return []
        if self._smoother is None:
            self._smoother = [ClassicSegmenter(cfg.model_copy(update={
                "ridge_sigma_px": float(sig), "second_look_below": 0.0}))
                for sig in cfg.second_look_sigmas_px]
        looks = [(seg, False) for seg in self._smoother]
        if dark_clip_depth(image, invert=cfg.invert) >= cfg.second_look_min_clip:
            looks.insert(0, (self, True))
        return looks

    @property
    def bar_offset_px(self) -> int:
        """Side-sample offset of the bar detector: ~2.2 scope radii (saturated tubes look wider), in analysis pixels."""
        r = self.config.scope_radius_mm / self.config.pixel_mm / max(self.config.classic_scale, 1)
        return max(int(round(2.2 * r)), 2)


def _label_medians(lab: np.ndarray, val: np.ndarray, n: int) -> np.ndarray:
    """Per-label median (n,) float32 (the upper one for even counts; 0 for absent labels) of
    positive float32 values ``val`` with labels ``lab`` (int, in [0, n)).

    One sort of int64 keys (label, value bits): positive floats order as their bit patterns.
    """
    key = np.sort((lab.astype(np.int64) << 31) | val.astype(np.float32).view(np.int32))
    counts = np.bincount(lab, minlength=n)
    starts = np.cumsum(counts) - counts
    has = counts > 0
    out = np.zeros(n, dtype=np.float32)
    out[has] = (key[starts[has] + counts[has] // 2] & 0x7FFFFFFF).astype(np.int32).view(np.float32)
    return out
