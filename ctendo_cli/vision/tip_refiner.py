"""The ``learned`` method's tip refiner: a small net that finds the tip in a full-resolution patch.

The U-Net segmenter (:mod:`ctendo_cli.vision.unet`) sees the frame at a quarter of its
resolution, where the tip's end cap is under one pixel; step 3 then finds the end on the
full-resolution intensity profile along the scope's axis (:func:`ctendo_cli.vision.refine.refine_tip`).
That profile is misled where something as dark as the scope touches the tip (a partial cover,
fluid, a collinear rim, a band the tip crosses). The refiner looks at the 2-D context instead:
a fully convolutional net (:func:`ctendo_cli.vision.unet.build_unet`, 3 levels, 8-32 channels,
~30 k parameters) maps a :data:`PATCH_PX` square around the path's end to a tip heat map
(a Gaussian of ``HEAT_SIGMA_PX`` at the true tip; zero where the patch holds no tip).
:meth:`TipRefiner.locate` returns the heat map's peak, sub-pixel, and its height; the detector
uses it as a hint (:meth:`ctendo_cli.vision.detector.TipDetector._tip_on`): where the
profile's tip lies farther than ``HINT_GUARD_PX`` from a confident peak (``refiner_min_peak``),
the peak wins; from ``refiner_sure_peak`` the peak alone is evidence enough (a tip ahead of a
path that stopped short or on the skeleton past the end cut, a tip beside a dark wall that the
path test would take for a rim's). Training: :mod:`ctendo_cli.vision.tip_refiner_train`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli.vision.numeric import peak_centroid
from ctendo_cli.vision.unet import WEIGHTS_DIR

DEFAULT_REFINER_WEIGHTS = WEIGHTS_DIR / "tip_refiner.pt"
REFINER_FORMAT = "ctendo.tip_refiner/1"

#: Side of the square the refiner sees, full-resolution px (the tip may lie up to ~28 px from
#: the point it is centred on).
PATCH_PX = 64


def crop_patch(image: np.ndarray, center_uv: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``size`` x ``size`` square of ``image`` (H, W) centred on the pixel nearest
    ``center_uv`` (2,) px, edge-padded where it leaves the image; and the patch origin (2,) px
    (u, v of its pixel (0, 0) in the image)."""
    h, w = image.shape
    c = np.round(np.asarray(center_uv, dtype=float)).astype(int)
    u0, v0 = int(c[0]) - size // 2, int(c[1]) - size // 2
    cu0, cv0 = min(max(u0, 0), w), min(max(v0, 0), h)
    cu1, cv1 = max(min(u0 + size, w), 0), max(min(v0 + size, h), 0)
    part = image[cv0:cv1, cu0:cu1]
    if part.shape != (size, size):
        if part.size == 0:
            part = np.full((size, size), float(image[min(max(c[1], 0), h - 1), min(max(c[0], 0), w - 1)]),
                           dtype=image.dtype)
        else:
            part = np.pad(part, ((cv0 - v0, v0 + size - cv1), (cu0 - u0, u0 + size - cu1)), mode="edge")
    return part, np.array([u0, v0], dtype=float)


class TipRefiner:
    """The trained refiner: :meth:`locate` the tip near a point of a normalised frame."""

    def __init__(self, model, patch_px: int = PATCH_PX, distal_end: str = "hemisphere") -> None:
        self.model = model
        self.patch_px = int(patch_px)
        self.distal_end = distal_end  # the end shape of the frames it was trained on

    @classmethod
    def load(cls, path: str | Path | None = None) -> "TipRefiner":
        """Load weights (default: the shipped ``vision/weights/tip_refiner.pt``)."""
        from ctendo_cli.vision.unet import load_checkpoint

        ck, model = load_checkpoint(path or DEFAULT_REFINER_WEIGHTS, REFINER_FORMAT,
                                    what="tip refiner", train_hint="ctendo train-tip-refiner")
        # weights from before the setting were trained on hemispherical ends
        return cls(model, int(ck["input_px"]),
                   (ck.get("meta") or {}).get("distal_end", "hemisphere"))

    def heat(self, patch: np.ndarray) -> np.ndarray:
        """Tip probability (P, P) for a (P, P) float32 patch of a normalised frame."""
        import torch

        with torch.inference_mode():
            out = self.model(torch.from_numpy(np.ascontiguousarray(patch, dtype=np.float32))[None, None])
        return torch.sigmoid(out[0, 0]).numpy()

    def locate(self, image: np.ndarray, center_uv: np.ndarray) -> tuple[np.ndarray, float]:
        """The tip near ``center_uv`` (2,) px in ``image`` (H, W), normalised, scope dark.

        Returns the heat map's peak (2,) full-resolution px (the heat-weighted centre of the
        5 x 5 pixels around the maximum) and its height in [0, 1] (low: no tip in the patch).
        """
        patch, origin = crop_patch(image, center_uv, self.patch_px)
        uv, peak = peak_centroid(self.heat(patch))
        return uv + origin, peak

