"""The ``learned`` segmenter: the tiny U-Net (:mod:`ctendo_cli.vision.unet`) on the CPU, with
the tip refiner (:mod:`ctendo_cli.vision.tip_refiner`) for :meth:`LearnedSegmenter.locate_tip`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ctendo_cli.vision.numeric import peak_centroid
from ctendo_cli.vision.unet import DEFAULT_WEIGHTS, UNET_FORMAT, load_checkpoint

if TYPE_CHECKING:
    from ctendo_cli.vision.tip_refiner import TipRefiner


class LearnedSegmenter:
    """:class:`~ctendo_cli.vision.types.Segmenter` running the tiny U-Net on the CPU."""

    name = "learned"

    def __init__(self, model, input_px: int, *, threshold: float = 0.5) -> None:
        self.model = model
        self.input_px = int(input_px)
        self.threshold = float(threshold)
        self.heat_threshold = 0.3
        self.downsample = 512 / self.input_px  # training frames were 512 px wide
        self.last_tip_uv: np.ndarray | None = None  # the heat map's tip, full-res px
        self.refiner: TipRefiner | None = None
        # The detector to try where the network finds no tip (a faint or odd shaft it does not
        # segment); a look only there: where it finds an unsure tip, the refiner's is better.
        self.fallback = None
        self.second_look_below = 0.0

    def second_looks(self, image: np.ndarray) -> list:
        """The fallback detector's look where this one finds no tip (see
        :class:`~ctendo_cli.vision.types.Segmenter`); none without a fallback."""
        return [(self.fallback, False)] if self.fallback is not None else []

    @classmethod
    def load(cls, path: str | Path | None = None, *, threshold: float = 0.5,
             refiner: "TipRefiner | None" = None) -> "LearnedSegmenter":
        """Load weights (default: the shipped ``vision/weights/tip_unet.pt``); ``refiner``: the
        tip refiner :meth:`locate_tip` uses (none: the detector's profile alone)."""
        ck, model = load_checkpoint(path or DEFAULT_WEIGHTS, UNET_FORMAT, what="tip U-Net",
                                    train_hint="ctendo train-tip")
        seg = cls(model, ck["input_px"], threshold=threshold)
        seg.refiner = refiner
        return seg

    def locate_tip(self, image: np.ndarray, near_uv: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The refiner's tip near ``near_uv`` in the normalised frame: ((2,) px, heat-map peak
        in [0, 1]); None without a refiner."""
        if self.refiner is None or not np.all(np.isfinite(near_uv)):
            return None
        return self.refiner.locate(image, near_uv)

    def probabilities(self, image: np.ndarray) -> np.ndarray:
        """Scope probability (h, w) at the network's input size (also sets ``last_tip_uv``)."""
        import cv2
        import torch

        h, w = image.shape
        # A fixed pixel scale (the training frames' 512 -> 128), whatever the frame's size, so
        # a region of interest looks to the network as it does in a whole frame.
        s = float(self.downsample)
        small = cv2.resize(image, (max(int(round(w / s)), 8), max(int(round(h / s)), 8)),
                           interpolation=cv2.INTER_AREA)
        s = w / small.shape[1]
        with torch.inference_mode():
            out = self.model(torch.from_numpy(np.ascontiguousarray(small, dtype=np.float32))[None, None])
        prob = torch.sigmoid(out[0, 0]).numpy()
        self.last_tip_uv = None
        if out.shape[1] > 1:
            (cu, cv), peak = peak_centroid(torch.sigmoid(out[0, 1]).numpy())
            if peak >= self.heat_threshold:
                self.last_tip_uv = np.array([(cu + 0.5) * s - 0.5, (cv + 0.5) * s - 0.5])
        return prob

    def segment(self, image: np.ndarray) -> np.ndarray:
        return self.probabilities(image) > self.threshold
