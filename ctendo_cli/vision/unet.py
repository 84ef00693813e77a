"""The ``learned`` segmenter: a tiny U-Net (torch, CPU) trained on simulated frames.

The network sees the normalised frame downsampled to ``input_px`` (128 x 128 for 512 x 512
frames: the 3 mm scope is ~2 px wide there, enough to segment it, and the sub-pixel tip comes
from the full-resolution refinement of :func:`ctendo_cli.vision.detect.refine_tip`). Four
levels, 8-32 channels, ~40 k parameters (~0.2 MB of weights), ~10 ms per frame on one core.

Training (:func:`train_unet`, ``ctendo train-tip``) uses frames from
:func:`ctendo_cli.vision.training.make_training_set`: several random phantoms (the anatomy
generator's and synthetic heads), random scope shapes, noise, blur, contrast, gamma,
occluders, frames without a scope, and the 8 flips/transposes of every frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "tip_unet.pt"


def build_unet(channels: tuple[int, ...] = (8, 16, 32, 32)):
    """A small U-Net: 1 input channel (the frame), 1 output (scope logit per pixel)."""
    import torch
    from torch import nn

    def block(cin: int, cout: int) -> nn.Sequential:
        return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                             nn.ReLU(inplace=True),
                             nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                             nn.ReLU(inplace=True))

    class TinyUNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            c = list(channels)
            self.channels = tuple(c)
            self.down = nn.ModuleList([block(1, c[0])] + [block(c[i - 1], c[i])
                                                          for i in range(1, len(c))])
            self.up = nn.ModuleList([block(c[i] + c[i - 1], c[i - 1])
                                     for i in range(len(c) - 1, 0, -1)])
            self.head = nn.Conv2d(c[0], 1, 1)

        def forward(self, x):
            skips = []
            for i, blk in enumerate(self.down):
                x = blk(x if i == 0 else nn.functional.max_pool2d(x, 2))
                skips.append(x)
            for j, blk in enumerate(self.up):
                skip = skips[-2 - j]
                x = nn.functional.interpolate(x, size=skip.shape[-2:], mode="nearest")
                x = blk(torch.cat([x, skip], dim=1))
            return self.head(x)

    return TinyUNet()


@dataclass
class TrainReport:
    """Loss per epoch, wall time, and the settings used."""

    losses: list[float]
    time_s: float
    n_frames: int
    epochs: int
    params: int


def _dihedral(x: np.ndarray, k: int) -> np.ndarray:
    """One of the 8 flips/transposes of the last two axes."""
    if k & 4:
        x = np.swapaxes(x, -1, -2)
    if k & 1:
        x = x[..., ::-1]
    if k & 2:
        x = x[..., ::-1, :]
    return x


def train_unet(images: np.ndarray, masks: np.ndarray, *, epochs: int = 6, batch: int = 32,
               lr: float = 3e-3, seed: int = 0, threads: int = 2, channels=(8, 16, 32, 32),
               max_steps: int | None = None, crop_px: int | None = 64, log=None):
    """Train a :func:`build_unet` on (N, h, w) float32 images in [0, 1] and (N, h, w) masks.

    Loss: binary cross-entropy (positive weight for the thin scope) plus soft Dice. Each batch
    gets a random flip/transpose; with ``crop_px`` each sample is a random crop of that size
    (centred on a scope pixel two times in three), which a fully convolutional net allows and
    which makes a CPU step ~4x cheaper. Returns ``(model, TrainReport)``; deterministic for a seed
    on one machine.
    """
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(max(int(threads), 1))
    rng = np.random.default_rng(seed)
    model = build_unet(tuple(channels))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    n = len(images)
    steps_per_epoch = max(n // batch, 1)
    total = epochs * steps_per_epoch if max_steps is None else min(max_steps, epochs * steps_per_epoch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(total, 1),
                                                pct_start=0.15)
    pos_weight = torch.tensor(4.0)
    losses: list[float] = []
    t0 = time.perf_counter()
    h, w = images.shape[1:]
    on = [np.flatnonzero(m.ravel()) for m in masks]

    def crops(sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if crop_px is None or crop_px >= min(h, w):
            return images[sel], masks[sel]
        c = int(crop_px)
        xs = np.empty((len(sel), c, c), dtype=np.float32)
        ys = np.empty((len(sel), c, c), dtype=masks.dtype)
        for r, i in enumerate(sel):
            if len(on[i]) and rng.random() < 2 / 3:
                v, u = divmod(int(on[i][rng.integers(len(on[i]))]), w)
                v0 = int(np.clip(v - c // 2 + rng.integers(-c // 4, c // 4 + 1), 0, h - c))
                u0 = int(np.clip(u - c // 2 + rng.integers(-c // 4, c // 4 + 1), 0, w - c))
            else:
                v0, u0 = int(rng.integers(h - c + 1)), int(rng.integers(w - c + 1))
            xs[r] = images[i, v0:v0 + c, u0:u0 + c]
            ys[r] = masks[i, v0:v0 + c, u0:u0 + c]
        return xs, ys

    step = 0
    model.train()
    for ep in range(epochs):
        perm = rng.permutation(n)
        ep_loss, ep_n = 0.0, 0
        for b in range(steps_per_epoch):
            if step >= total:
                break
            sel = perm[b * batch:(b + 1) * batch]
            k = int(rng.integers(8))
            xs, ys = crops(sel)
            xb = torch.from_numpy(np.ascontiguousarray(_dihedral(xs, k)))[:, None]
            yb = torch.from_numpy(np.ascontiguousarray(_dihedral(ys, k)).astype(np.float32))[:, None]
            logits = model(xb)
            bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, yb,
                                                                       pos_weight=pos_weight)
            p = torch.sigmoid(logits)
            inter = (p * yb).sum(dim=(1, 2, 3))
            denom = p.sum(dim=(1, 2, 3)) + yb.sum(dim=(1, 2, 3))
            dice = 1.0 - (2 * inter + 1.0) / (denom + 1.0)
            loss = bce + dice.mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            ep_loss += float(loss.detach()) * len(sel)
            ep_n += len(sel)
            step += 1
        if ep_n:
            losses.append(ep_loss / ep_n)
            if log is not None:
                log(f"epoch {ep + 1}/{epochs}: loss {losses[-1]:.4f} ({time.perf_counter() - t0:.0f} s)")
        if step >= total:
            break
    model.eval()
    n_params = sum(p.numel() for p in model.parameters())
    return model, TrainReport(losses, time.perf_counter() - t0, n, epochs, n_params)


def save_weights(model, path: str | Path, *, input_px: int, meta: dict | None = None) -> Path:
    """Save the state dict with its architecture and input size (torch .pt)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from ctendo_cli.io.artifacts import atomic_path

    with atomic_path(path) as tmp:
        torch.save({"format": "ctendo.tip_unet/1", "channels": list(model.channels),
                    "input_px": int(input_px), "meta": meta or {},
                    "state_dict": model.state_dict()}, tmp)
    return path


class LearnedSegmenter:
    """:class:`~ctendo_cli.vision.detect.Segmenter` running the tiny U-Net on the CPU."""

    name = "learned"

    def __init__(self, model, input_px: int, *, threshold: float = 0.5) -> None:
        self.model = model
        self.input_px = int(input_px)
        self.threshold = float(threshold)

    @classmethod
    def load(cls, path: str | Path | None = None, *, threshold: float = 0.5) -> "LearnedSegmenter":
        """Load weights (default: the shipped ``vision/weights/tip_unet.pt``)."""
        import torch

        p = Path(path) if path else DEFAULT_WEIGHTS
        if not p.is_file():
            raise CtendoError("tip U-Net weights not found (train them with `ctendo train-tip`)", p)
        try:
            ck = torch.load(p, map_location="cpu", weights_only=True)
            if ck.get("format") != "ctendo.tip_unet/1":
                raise ValueError("not a ctendo tip U-Net file")
            model = build_unet(tuple(ck["channels"]))
            model.load_state_dict(ck["state_dict"])
        except Exception as exc:  # torch raises many kinds for a bad file
            raise CtendoError(f"cannot load tip U-Net weights ({exc})", p) from None
        model.eval()
        return cls(model, ck["input_px"], threshold=threshold)

    def probabilities(self, image: np.ndarray) -> np.ndarray:
        """Scope probability (h, w) at the network's input size."""
        import cv2
        import torch

        h, w = image.shape
        s = max(w, h) / self.input_px
        small = cv2.resize(image, (int(round(w / s)), int(round(h / s))), interpolation=cv2.INTER_AREA)
        with torch.inference_mode():
            logit = self.model(torch.from_numpy(np.ascontiguousarray(small, dtype=np.float32))[None, None])
        return torch.sigmoid(logit)[0, 0].numpy()

    def segment(self, image: np.ndarray) -> np.ndarray:
        return self.probabilities(image) > self.threshold
