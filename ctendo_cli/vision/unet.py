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
from typing import TYPE_CHECKING

import numpy as np

from ctendo_cli.errors import CtendoError

if TYPE_CHECKING:
    from ctendo_cli.vision.tip_refiner import TipRefiner

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "tip_unet.pt"
UNET_FORMAT = "ctendo.tip_unet/1"


def build_unet(channels: tuple[int, ...] = (8, 16, 32, 32), out_channels: int = 2):
    """A small U-Net: 1 input channel (the frame); outputs per pixel the scope logit and (with
    ``out_channels=2``) a tip heat-map logit."""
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
            self.out_channels = int(out_channels)
            self.down = nn.ModuleList([block(1, c[0])] + [block(c[i - 1], c[i])
                                                          for i in range(1, len(c))])
            self.up = nn.ModuleList([block(c[i] + c[i - 1], c[i - 1])
                                     for i in range(len(c) - 1, 0, -1)])
            self.head = nn.Conv2d(c[0], out_channels, 1)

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


def _dihedral_points_heat(heat: np.ndarray, k: int) -> np.ndarray:
    """Heat maps are images: they take the same flip/transpose as the frames."""
    return _dihedral(heat, k)


def _dihedral(x: np.ndarray, k: int) -> np.ndarray:
    """One of the 8 flips/transposes of the last two axes."""
    if k & 4:
        x = np.swapaxes(x, -1, -2)
    if k & 1:
        x = x[..., ::-1]
    if k & 2:
        x = x[..., ::-1, :]
    return x


def train_unet(images: np.ndarray, masks: np.ndarray, tips: np.ndarray | None = None, *,
               epochs: int = 6, batch: int = 32,
               lr: float = 3e-3, seed: int = 0, threads: int = 2, channels=(8, 16, 32, 32),
               max_steps: int | None = None, crop_px: int | None = 64, log=None):
    """Train a :func:`build_unet` on (N, h, w) float32 images in [0, 1] and (N, h, w) masks.

    ``tips`` (N, 2) are the tip positions in input pixels (NaN: no scope); with them the second
    output learns a Gaussian tip heat map (sigma 1 input px). Loss: binary cross-entropy
    (positive weight for the thin scope) plus soft Dice, plus the heat map's weighted BCE. Each batch
    gets a random flip/transpose; with ``crop_px`` each sample is a random crop of that size
    (centred on a scope pixel two times in three; with ``tips``: on the tip 40 %, a scope pixel
    35 %), which a fully convolutional net allows and
    which makes a CPU step ~4x cheaper. Returns ``(model, TrainReport)``; deterministic for a seed
    on one machine.
    """
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(max(int(threads), 1))
    rng = np.random.default_rng(seed)
    model = build_unet(tuple(channels), out_channels=2 if tips is not None else 1)
    n = len(images)
    pos_weight = torch.tensor(4.0)
    t0 = time.perf_counter()
    h, w = images.shape[1:]
    on = [np.flatnonzero(m.ravel()) for m in masks]

    def crops(sel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = int(crop_px) if crop_px is not None and crop_px < min(h, w) else None
        cc = c if c is not None else h
        xs = np.empty((len(sel), cc, cc if c is not None else w), dtype=np.float32)
        ys = np.empty(xs.shape, dtype=masks.dtype)
        tp = np.full((len(sel), 2), np.nan)
        for r, i in enumerate(sel):
            if c is None:
                v0 = u0 = 0
            elif tips is None:
                # Mask only: a scope pixel two times in three, else anywhere.
                if len(on[i]) and rng.random() < 2 / 3:
                    v, u = divmod(int(on[i][rng.integers(len(on[i]))]), w)
                    v0 = int(np.clip(v - c // 2 + rng.integers(-c // 4, c // 4 + 1), 0, h - c))
                    u0 = int(np.clip(u - c // 2 + rng.integers(-c // 4, c // 4 + 1), 0, w - c))
                else:
                    v0, u0 = int(rng.integers(h - c + 1)), int(rng.integers(w - c + 1))
            else:
                pick = rng.random()
                if np.all(np.isfinite(tips[i])) and pick < 0.4:
                    u, v = tips[i]
                elif len(on[i]) and pick < 0.75:
                    v, u = divmod(int(on[i][rng.integers(len(on[i]))]), w)
                else:
                    u, v = rng.uniform(0, w), rng.uniform(0, h)
                v0 = int(np.clip(v - c // 2 + rng.integers(-c // 4, c // 4 + 1), 0, h - c))
                u0 = int(np.clip(u - c // 2 + rng.integers(-c // 4, c // 4 + 1), 0, w - c))
            xs[r] = images[i, v0:v0 + xs.shape[1], u0:u0 + xs.shape[2]]
            ys[r] = masks[i, v0:v0 + xs.shape[1], u0:u0 + xs.shape[2]]
            if tips is not None:
                tp[r] = tips[i] - [u0, v0]
        return xs, ys, tp

    def heat(tp: np.ndarray, k: int, shape: tuple[int, int]) -> np.ndarray:
        hh, ww = shape
        yy, xx = np.mgrid[0:hh, 0:ww].astype(np.float32)
        out = np.zeros((len(tp), hh, ww), dtype=np.float32)
        for r, (u, v) in enumerate(tp):
            if np.isfinite(u):
                out[r] = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 2.0)
        return _dihedral_points_heat(out, k)

    def batch_loss(sel: np.ndarray, k: int):
        xs, ys, tp = crops(sel)
        xb = torch.from_numpy(np.ascontiguousarray(_dihedral(xs, k)))[:, None]
        yb = torch.from_numpy(np.ascontiguousarray(_dihedral(ys, k)).astype(np.float32))[:, None]
        out = model(xb)
        logits = out[:, :1]
        bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, yb,
                                                                   pos_weight=pos_weight)
        if tips is not None:
            hb = torch.from_numpy(np.ascontiguousarray(heat(tp, k, xs.shape[1:])))[:, None]
            bce = bce + torch.nn.functional.binary_cross_entropy_with_logits(
                out[:, 1:2], hb, pos_weight=torch.tensor(30.0))
        p = torch.sigmoid(logits)
        inter = (p * yb).sum(dim=(1, 2, 3))
        denom = p.sum(dim=(1, 2, 3)) + yb.sum(dim=(1, 2, 3))
        dice = 1.0 - (2 * inter + 1.0) / (denom + 1.0)
        return bce + dice.mean()

    losses = fit_model(model, n, batch_loss, epochs=epochs, batch=batch, lr=lr, rng=rng,
                       max_steps=max_steps, log=log)
    n_params = sum(p.numel() for p in model.parameters())
    return model, TrainReport(losses, time.perf_counter() - t0, n, epochs, n_params)


def fit_model(model, n: int, batch_loss, *, epochs: int, batch: int, lr: float,
              rng: np.random.Generator, max_steps: int | None = None, log=None) -> list[float]:
    """The training loop both nets share: AdamW with a one-cycle schedule over ``epochs``
    passes of ``n`` samples in random batches of ``batch``; ``batch_loss(indices, k)`` returns
    the batch's loss tensor, ``k`` (0-7) its random flip/transpose. Leaves the model in eval
    mode; returns the mean loss per epoch."""
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(n // batch, 1)
    total = epochs * steps_per_epoch if max_steps is None else min(max_steps, epochs * steps_per_epoch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(total, 1),
                                                pct_start=0.15)
    losses: list[float] = []
    t0 = time.perf_counter()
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
            loss = batch_loss(sel, k)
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
    return losses


def save_weights(model, path: str | Path, *, input_px: int, meta: dict | None = None,
                 fmt: str = UNET_FORMAT) -> Path:
    """Save the state dict with its architecture, input size and format tag (torch .pt)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from ctendo_cli.io.artifacts import atomic_path

    with atomic_path(path) as tmp:
        torch.save({"format": fmt, "channels": list(model.channels),
                    "out_channels": int(getattr(model, "out_channels", 1)),
                    "input_px": int(input_px), "meta": meta or {},
                    "state_dict": model.state_dict()}, tmp)
    return path


def load_checkpoint(path: str | Path, fmt: str, *, what: str, train_hint: str):
    """``(checkpoint dict, model in eval mode)`` from a :func:`save_weights` file of format
    ``fmt``; :class:`CtendoError` naming ``what`` for a missing or unreadable file."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise CtendoError(f"{what} weights not found (train them with `{train_hint}`)", p)
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
        if ck.get("format") != fmt:
            raise ValueError(f"not a {fmt} file")
        model = build_unet(tuple(ck["channels"]), out_channels=int(ck.get("out_channels", 1)))
        model.load_state_dict(ck["state_dict"])
    except Exception as exc:  # torch raises many kinds for a bad file
        raise CtendoError(f"cannot load {what} weights ({exc})", p) from None
    return ck, fold_batchnorm(model.eval())


def fold_batchnorm(model):
    """Fold each block's batch norms into the convolutions before them, in place (eval mode:
    the same outputs to float rounding, a third fewer layers to run on the CPU)."""
    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for blocks in (model.down, model.up):
        for j, blk in enumerate(blocks):
            layers, out = list(blk), []
            for layer in layers:
                if isinstance(layer, nn.BatchNorm2d) and out and isinstance(out[-1], nn.Conv2d):
                    out[-1] = fuse_conv_bn_eval(out[-1], layer)
                else:
                    out.append(layer)
            blocks[j] = nn.Sequential(*out)
    return model


class LearnedSegmenter:
    """:class:`~ctendo_cli.vision.detect.Segmenter` running the tiny U-Net on the CPU."""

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
        :class:`~ctendo_cli.vision.detect.Segmenter`); none without a fallback."""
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
            hm = torch.sigmoid(out[0, 1]).numpy()
            v, u = np.unravel_index(int(np.argmax(hm)), hm.shape)
            if hm[v, u] >= self.heat_threshold:
                v0, v1 = max(v - 2, 0), min(v + 3, hm.shape[0])
                u0, u1 = max(u - 2, 0), min(u + 3, hm.shape[1])
                win = hm[v0:v1, u0:u1]
                yy, xx = np.mgrid[v0:v1, u0:u1]
                cu, cv = float((win * xx).sum() / win.sum()), float((win * yy).sum() / win.sum())
                self.last_tip_uv = np.array([(cu + 0.5) * s - 0.5, (cv + 0.5) * s - 0.5])
        return prob

    def segment(self, image: np.ndarray) -> np.ndarray:
        return self.probabilities(image) > self.threshold
