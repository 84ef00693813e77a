"""Training the ``learned`` method's tip refiner (:mod:`ctendo_cli.vision.tip_refiner`).

Training (:func:`refiner_training_set`, :func:`train_refiner`, ``ctendo train-tip-refiner``)
uses simulated frames: patches around the true tip (offset up to :data:`TRAIN_OFFSET_PX`),
patches on the shaft far from the tip and in frames without a scope (no tip), and patches
where the detector without the refiner puts its tip, right or wrong, so the net learns the
cases the profile gets wrong. Patches are kept at :data:`TRAIN_PATCH_PX` so each sample is a
random :data:`PATCH_PX` crop of it. Pixel scale: the frames' 0.42 mm per pixel.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ctendo_cli.vision.tip_refiner import PATCH_PX, REFINER_FORMAT, crop_patch
from ctendo_cli.vision.unet import build_unet
from ctendo_cli.vision.unet_train import TrainReport, _dihedral, fit_model

#: Side of the stored training patches (random PATCH_PX crops of them are the samples).
TRAIN_PATCH_PX = 96
#: Training patches around the tip are centred up to this far from it in u and v, px.
TRAIN_OFFSET_PX = 20.0
#: Width of the target heat map's Gaussian, px.
HEAT_SIGMA_PX = 1.5
#: A shaft pixel this far from the tip makes a patch without a tip, px.
FAR_FROM_TIP_PX = 60.0


def refiner_training_set(pool, n: int, seed: int, *, detectors=(), no_scope_fraction: float = 0.3
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Training patches from ``n`` simulated frames over ``pool`` (see :mod:`training`).

    Per frame with a scope whose tip is in the image: two patches centred up to
    :data:`TRAIN_OFFSET_PX` from the tip, and one on the shaft :data:`FAR_FROM_TIP_PX` or more
    from it (no tip); per frame without: one at a random point. Per frame and detector in
    ``detectors`` (:class:`~ctendo_cli.vision.detector.TipDetector`): one where it puts the tip,
    found or not (jittered by 1.5 px). Returns ``X`` (N, TRAIN_PATCH_PX, TRAIN_PATCH_PX)
    float16, normalised frames, and ``T`` (N, 2) float32 the tip in patch px (NaN: none).
    """
    from ctendo_cli.vision.preprocess import normalise_image
    from ctendo_cli.vision.training import simulated_frames

    rng = np.random.default_rng(seed + 7919)  # not the frames' own stream
    P = TRAIN_PATCH_PX
    xs: list[np.ndarray] = []
    ts: list[np.ndarray] = []

    def add(img: np.ndarray, center: np.ndarray, tip: np.ndarray | None) -> None:
        patch, origin = crop_patch(img, center, P)
        t = tip - origin if tip is not None else np.full(2, np.nan)
        xs.append(patch.astype(np.float16))
        ts.append(t if np.all((t >= -2) & (t < P + 2)) else np.full(2, np.nan))

    for f in simulated_frames(pool, n, seed, no_scope_fraction=no_scope_fraction):
        img = normalise_image(f.image)
        h, w = img.shape
        tip = f.tip_uv if (f.has_scope and np.all(np.isfinite(f.tip_uv))
                           and 0 <= f.tip_uv[0] < w and 0 <= f.tip_uv[1] < h) else None
        if tip is not None:
            for _ in range(2):
                add(img, tip + rng.uniform(-TRAIN_OFFSET_PX, TRAIN_OFFSET_PX, 2), tip)
            vv, uu = np.nonzero(f.mask)
            far = np.flatnonzero(np.hypot(uu - tip[0], vv - tip[1]) >= FAR_FROM_TIP_PX)
            if len(far):
                k = far[rng.integers(len(far))]
                add(img, np.array([uu[k], vv[k]], dtype=float), tip)
        elif not f.has_scope:
            add(img, rng.uniform([0, 0], [w, h]), None)
        for det in detectors:
            d = det.detect(f.image)
            if np.all(np.isfinite(d.uv)):
                add(img, d.uv + rng.normal(0.0, 1.5, 2), tip)
    return np.stack(xs), np.stack(ts).astype(np.float32)


def train_refiner(patches: np.ndarray, tips: np.ndarray, *, epochs: int = 6, batch: int = 64,
                  lr: float = 3e-3, seed: int = 0, threads: int = 2, channels=(8, 16, 32),
                  crop_px: int = PATCH_PX, max_steps: int | None = None, log=None):
    """Train the refiner on ``patches`` (N, S, S) and their tips ``tips`` (N, 2) patch px (NaN:
    none), from :func:`refiner_training_set`. Each sample is a random ``crop_px`` crop with a
    random flip/transpose per batch; the loss is the heat map's binary cross-entropy (positive
    weight 20 for the small peak). Returns ``(model, TrainReport)``; deterministic for a seed
    on one machine."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(max(int(threads), 1))
    rng = np.random.default_rng(seed)
    model = build_unet(tuple(channels), out_channels=1)
    n, S = len(patches), patches.shape[1]
    C = min(int(crop_px), S)
    yy, xx = np.mgrid[0:C, 0:C].astype(np.float32)
    pos_weight = torch.tensor(20.0)

    def batch_loss(sel: np.ndarray, k: int):
        off = rng.integers(0, S - C + 1, (len(sel), 2))
        xs = np.stack([patches[i, o[1]:o[1] + C, o[0]:o[0] + C] for i, o in zip(sel, off)]).astype(np.float32)
        hs = np.zeros_like(xs)
        for r, (i, o) in enumerate(zip(sel, off)):
            if np.isfinite(tips[i, 0]):
                u, v = tips[i] - o
                hs[r] = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2.0 * HEAT_SIGMA_PX ** 2))
        xb = torch.from_numpy(np.ascontiguousarray(_dihedral(xs, k)))[:, None]
        hb = torch.from_numpy(np.ascontiguousarray(_dihedral(hs, k)))[:, None]
        return torch.nn.functional.binary_cross_entropy_with_logits(model(xb), hb, pos_weight=pos_weight)

    t0 = time.perf_counter()
    losses = fit_model(model, n, batch_loss, epochs=epochs, batch=batch, lr=lr, rng=rng,
                       max_steps=max_steps, log=log)
    n_params = sum(p.numel() for p in model.parameters())
    return model, TrainReport(losses, time.perf_counter() - t0, n, epochs, n_params)


def save_refiner(model, path: str | Path, *, meta: dict | None = None) -> Path:
    """Save the refiner's weights with its architecture and patch size (torch .pt)."""
    from ctendo_cli.vision.unet_train import save_weights

    return save_weights(model, path, input_px=PATCH_PX, meta=meta, fmt=REFINER_FORMAT)

