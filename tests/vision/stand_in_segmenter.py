"""A tiny stand-in for a prompt-driven foundation segmenter (the plug-in protocol's test model).

Its "weights" file is a torch state dict of one 5x5 convolution (a dark-line kernel) saved by
the test; ``segment`` runs it at half resolution and thresholds the response.
"""

from __future__ import annotations

import numpy as np


class StandInSegmenter:
    name = "stand-in"

    def __init__(self, weights=None, prompt: str = "") -> None:
        import torch

        if weights is None:
            raise ValueError("the stand-in needs its weights file")
        sd = torch.load(weights, map_location="cpu", weights_only=True)
        self.conv = torch.nn.Conv2d(1, 1, 5, padding=2)
        self.conv.load_state_dict(sd)
        self.prompt = prompt

    def segment(self, image: np.ndarray) -> np.ndarray:
        import cv2
        import torch

        small = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
        with torch.inference_mode():
            r = self.conv(torch.from_numpy(small)[None, None])[0, 0].numpy()
        return r > 0.08
