"""The ``learned`` method's tip refiner: a small net that finds the tip in a full-resolution patch.

The U-Net segmenter (:mod:`ctendo_cli.vision.unet`) sees the frame at a quarter of its
resolution, where the tip's end cap is under one pixel; step 3 then finds the end on the
full-resolution intensity profile along the scope's axis (:func:`ctendo_cli.vision.detect.refine_tip`).
That profile is misled where something as dark as the scope touches the tip (a partial cover,
fluid, a collinear rim, a band the tip crosses). The refiner looks at the 2-D context instead:
a fully convolutional net (:func:`ctendo_cli.vision.unet.build_unet`, 3 levels, 8-32 channels,
~30 k parameters) maps a :data:`PATCH_PX` square around the path's end to a tip heat map
(a Gaussian of :data:`HEAT_SIGMA_PX` at the true tip; zero where the patch holds no tip).
:meth:`TipRefiner.locate` returns the heat map's peak, sub-pixel, and its height; the detector
uses it as a hint (:meth:`ctendo_cli.vision.detect.TipDetector._tip_on`): where the
profile's tip lies farther than ``HINT_GUARD_PX`` from a confident peak (``refiner_min_peak``),
the peak wins; from ``refiner_sure_peak`` the peak alone is evidence enough (a tip ahead of a
path that stopped short or on the skeleton past the end cut, a tip beside a dark wall that the
path test would take for a rim's).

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

from ctendo_cli.vision.unet import WEIGHTS_DIR, TrainReport, _dihedral, build_unet, fit_model

DEFAULT_REFINER_WEIGHTS = WEIGHTS_DIR / "tip_refiner.pt"
REFINER_FORMAT = "ctendo.tip_refiner/1"

#: Side of the square the refiner sees, full-resolution px (the tip may lie up to ~28 px from
#: the point it is centred on).
PATCH_PX = 64
#: Side of the stored training patches (random PATCH_PX crops of them are the samples).
TRAIN_PATCH_PX = 96
#: Training patches around the tip are centred up to this far from it in u and v, px.
TRAIN_OFFSET_PX = 20.0
#: Width of the target heat map's Gaussian, px.
HEAT_SIGMA_PX = 1.5
#: A shaft pixel this far from the tip makes a patch without a tip, px.
FAR_FROM_TIP_PX = 60.0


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

    def __init__(self, model, patch_px: int = PATCH_PX) -> None:
        self.model = model
        self.patch_px = int(patch_px)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "TipRefiner":
        """Load weights (default: the shipped ``vision/weights/tip_refiner.pt``)."""
        from ctendo_cli.vision.unet import load_checkpoint

        ck, model = load_checkpoint(path or DEFAULT_REFINER_WEIGHTS, REFINER_FORMAT,
                                    what="tip refiner", train_hint="ctendo train-tip-refiner")
        return cls(model, int(ck["input_px"]))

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
        hm = self.heat(patch)
        v, u = np.unravel_index(int(np.argmax(hm)), hm.shape)
        v0, v1, u0, u1 = max(v - 2, 0), min(v + 3, hm.shape[0]), max(u - 2, 0), min(u + 3, hm.shape[1])
        win = hm[v0:v1, u0:u1].astype(float)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        peak = np.array([(win * uu).sum(), (win * vv).sum()]) / max(win.sum(), 1e-12)
        return peak + origin, float(hm[v, u])


def refiner_training_set(pool, n: int, seed: int, *, detectors=(), no_scope_fraction: float = 0.3
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Training patches from ``n`` simulated frames over ``pool`` (see :mod:`training`).

    Per frame with a scope whose tip is in the image: two patches centred up to
    :data:`TRAIN_OFFSET_PX` from the tip, and one on the shaft :data:`FAR_FROM_TIP_PX` or more
    from it (no tip); per frame without: one at a random point. Per frame and detector in
    ``detectors`` (:class:`~ctendo_cli.vision.detect.TipDetector`): one where it puts the tip,
    found or not (jittered by 1.5 px). Returns ``X`` (N, TRAIN_PATCH_PX, TRAIN_PATCH_PX)
    float16, normalised frames, and ``T`` (N, 2) float32 the tip in patch px (NaN: none).
    """
    from ctendo_cli.vision.detect import normalise_image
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
    from ctendo_cli.vision.unet import save_weights

    return save_weights(model, path, input_px=PATCH_PX, meta=meta, fmt=REFINER_FORMAT)

