"""Training the tiny U-Net (:mod:`ctendo_cli.vision.unet`) and saving its weights.

Training (:func:`train_unet`, ``ctendo train-tip``) uses frames from
:func:`ctendo_cli.vision.training.make_training_set`: several random phantoms (the anatomy
generator's and synthetic heads), random scope shapes, noise, blur, contrast, gamma,
occluders, frames without a scope, and the 8 flips/transposes of every frame. The training
loop (:func:`fit_model`) and :func:`save_weights` serve the tip refiner's training too
(:mod:`ctendo_cli.vision.tip_refiner_train`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli.vision.unet import UNET_FORMAT, build_unet

DEFAULT_LR = 3e-3   # the one-cycle schedule's peak learning rate, training from scratch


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
               lr: float = DEFAULT_LR, seed: int = 0, threads: int = 2, channels=(8, 16, 32, 32),
               max_steps: int | None = None, crop_px: int | None = 64, model=None, log=None):
    """Train a :func:`build_unet` on (N, h, w) float32 images in [0, 1] and (N, h, w) masks
    (``model``: go on training that net, as trained, batch norms kept; ``channels`` is then its
    own).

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
    if model is None:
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

