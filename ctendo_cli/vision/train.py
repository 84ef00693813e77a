"""Training the learned tip detector (``ctendo train-tip``) on domain-randomised frames.

Frames come from :class:`ctendo_cli.phantom.xray_random.RandomXray`; each gives a crop for each
of the detector's two passes, cut exactly as :mod:`ctendo_cli.vision.learned` cuts them at
inference (the coarse pass's rescaled frame, the fine pass's crop around a coarse tip that is off
by up to a third of the crop), with the scope's width drawn around both passes' nominal widths
(users' pixel sizes are wrong by tens of percent). Targets: the scope mask and a Gaussian heat
map (sigma :data:`HEAT_SIGMA_PX` input pixels) at the tip. Loss: the mask's BCE, the heat
map's BCE weighted toward the peak, and, for crops with a tip, the cross-entropy of the heat
map's spatial softmax against the normalised Gaussian: the BCE alone lets every tip-like place
(a ring crossing the shaft, a wire's end) saturate near the same value, so the detector's
argmax among them is noise; the softmax term ranks the tip above all of them. Then the
confidence is calibrated on held-out frames.

This module imports the detector's inference code to cut its inputs; nothing in inference
imports it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ctendo_cli.vision.config import DetectConfig
from ctendo_cli.vision.learned import coarse_factor, fine_crop
from ctendo_cli.vision.preprocess import normalise_image, rescale, to_small_px

CROP_PX = 96               # training crop side (inference is fully convolutional: any size)
HEAT_SIGMA_PX = 1.2        # the heat map's Gaussian, input pixels
WIDTH_ERROR = (0.65, 1.5)  # true width / assumed width, log-uniform: a wrong pixel size
HEAT_PEAK_WEIGHT = 20.0    # the heat map's BCE weight is 1 + this * target
LEARNING_RATE = 3e-3       # the one-cycle schedule's peak
PEAK_CE_WEIGHT = 0.3       # weight of the cross-entropy of the heat map's spatial softmax


@dataclass
class Samples:
    """Network inputs (N, s, s) uint8 (frame * 255), masks (N, s, s) uint8 {0, 1}, tips (N, 2)
    input px (NaN: no tip in the crop)."""

    x: np.ndarray
    mask: np.ndarray
    tip: np.ndarray


def _coarse_sample(rng, norm, mask, tip, width_px, config):
    f = coarse_factor(norm.shape, width_px, config)
    small = rescale(norm, f)
    msmall = rescale(mask.astype(np.float32), f) > 0.4
    h, w = small.shape
    s = CROP_PX
    if h < s or w < s:  # pad small frames with their edge: the network sees borders there too
        ph, pw = max(s - h, 0), max(s - w, 0)
        small = np.pad(small, ((0, ph), (0, pw)), mode="edge")
        msmall = np.pad(msmall, ((0, ph), (0, pw)))
        h, w = small.shape
    t = to_small_px(tip, f)
    if np.isfinite(t[0]) and rng.random() < 0.6:
        u0 = int(np.clip(t[0] - rng.uniform(8, s - 8), 0, w - s))
        v0 = int(np.clip(t[1] - rng.uniform(8, s - 8), 0, h - s))
    else:
        u0, v0 = int(rng.integers(w - s + 1)), int(rng.integers(h - s + 1))
    t = t - [u0, v0]
    if not (np.isfinite(t[0]) and 0 <= t[0] <= s - 1 and 0 <= t[1] <= s - 1):
        t = np.full(2, np.nan)
    return small[v0:v0 + s, u0:u0 + s], msmall[v0:v0 + s, u0:u0 + s], t


def _fine_sample(rng, norm, mask, tip, width_px, config):
    import cv2

    f = config.fine_scope_px / width_px
    if np.isfinite(tip[0]):
        r = CROP_PX / 3.0 / f * math.sqrt(rng.random())
        a = rng.uniform(0, 2 * math.pi)
        centre = tip + r * np.array([math.cos(a), math.sin(a)])
    else:
        centre = np.array([rng.uniform(0, norm.shape[1]), rng.uniform(0, norm.shape[0])])
    crop, m = fine_crop(norm, centre, f, CROP_PX)
    mc = cv2.warpAffine(mask.astype(np.float32), m, (CROP_PX, CROP_PX), flags=cv2.INTER_LINEAR) > 0.4
    t = m[:, :2] @ tip + m[:, 2] if np.isfinite(tip[0]) else np.full(2, np.nan)
    return crop, mc, t


def frame_samples(rng: np.random.Generator, frame, config: DetectConfig) -> list[tuple]:
    """A coarse and a fine training sample ``(x, mask, tip)`` from one generated frame."""
    norm = normalise_image(frame.image)
    assumed = frame.width_px / float(np.exp(rng.uniform(*np.log(WIDTH_ERROR))))
    return [_coarse_sample(rng, norm, frame.mask, frame.tip_uv, assumed, config),
            _fine_sample(rng, norm, frame.mask, frame.tip_uv, assumed, config)]


_GEN = None  # the generator, inherited by forked workers


def _worker(args) -> Samples:
    seed, n, config = args
    rng = np.random.default_rng(seed)
    xs, ms, ts = [], [], []
    for _ in range(n):
        for x, m, t in frame_samples(rng, _GEN.frame(rng), config):
            xs.append(np.round(x * 255).astype(np.uint8))
            ms.append(m.astype(np.uint8))
            ts.append(t)
    return Samples(np.stack(xs), np.stack(ms), np.stack(ts).astype(np.float32))


def make_samples(generator, n_frames: int, seed: int, config: DetectConfig, *, processes: int = 1,
                 log=None) -> Samples:
    """Training samples from ``n_frames`` generated frames (two per frame), over ``processes``
    forked workers; deterministic for (seed, n_frames, processes)."""
    import multiprocessing as mp

    global _GEN
    _GEN = generator
    chunk = 50
    jobs = [(seed * 100003 + k, min(chunk, n_frames - k * chunk), config)
            for k in range(-(-n_frames // chunk))]
    parts = []
    t0 = time.perf_counter()
    if processes > 1:
        with mp.get_context("fork").Pool(processes) as pool:
            for k, part in enumerate(pool.imap(_worker, jobs)):
                parts.append(part)
                if log and (k + 1) % 10 == 0:
                    log(f"  {(k + 1) * chunk} frames in {time.perf_counter() - t0:.0f} s")
    else:
        parts = [_worker(j) for j in jobs]
    return Samples(np.concatenate([p.x for p in parts]), np.concatenate([p.mask for p in parts]),
                   np.concatenate([p.tip for p in parts]))


def heat_targets(tips: np.ndarray, size: int) -> np.ndarray:
    """(N, size, size) float32 Gaussians at ``tips`` (N, 2) input px; zero where NaN."""
    g = np.arange(size, dtype=np.float32)
    t = np.nan_to_num(tips, nan=-1e4)
    gu = np.exp(-0.5 * ((g[None, :] - t[:, :1]) / HEAT_SIGMA_PX) ** 2)
    gv = np.exp(-0.5 * ((g[None, :] - t[:, 1:]) / HEAT_SIGMA_PX) ** 2)
    return (gv[:, :, None] * gu[:, None, :]).astype(np.float32)


def _dihedral(x, k: int):
    if k & 4:
        x = x.transpose(-1, -2)
    if k & 1:
        x = x.flip(-1)
    if k & 2:
        x = x.flip(-2)
    return x


def train(samples: Samples, *, epochs: int, batch: int = 48, lr: float = LEARNING_RATE, seed: int = 0,
          threads: int = 2, max_steps: int | None = None, log=None, model=None,
          peak_ce_weight: float = PEAK_CE_WEIGHT):
    """Train :func:`ctendo_cli.vision.net.build_tipnet` on ``samples``; returns ``(model, losses
    per epoch, seconds)``. Each batch gets one random flip/transpose (8 kinds)."""
    import torch

    from ctendo_cli.vision.net import build_tipnet

    torch.manual_seed(seed)
    torch.set_num_threads(max(int(threads), 1))
    rng = np.random.default_rng(seed)
    model = model if model is not None else build_tipnet()
    n = len(samples.x)
    steps_per_epoch = max(n // batch, 1)
    total = steps_per_epoch * epochs if max_steps is None else min(max_steps, steps_per_epoch * epochs)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(total, 1), pct_start=0.1)
    heat_all = heat_targets(samples.tip, samples.x.shape[-1])
    losses, step, t0 = [], 0, time.perf_counter()
    model.train()
    for ep in range(epochs):
        order = rng.permutation(n)
        run = 0.0
        for b in range(steps_per_epoch):
            if step >= total:
                break
            idx = np.sort(order[b * batch:(b + 1) * batch])
            k = int(rng.integers(8))
            x = _dihedral(torch.from_numpy(samples.x[idx]).float().div_(255.0)[:, None], k)
            m = _dihedral(torch.from_numpy(samples.mask[idx]).float()[:, None], k)
            h = _dihedral(torch.from_numpy(heat_all[idx])[:, None], k)
            out = model(x.contiguous())
            loss_m = torch.nn.functional.binary_cross_entropy_with_logits(
                out[:, :1], m, pos_weight=torch.tensor(3.0))
            loss_h = (torch.nn.functional.binary_cross_entropy_with_logits(
                out[:, 1:], h, reduction="none") * (1.0 + HEAT_PEAK_WEIGHT * h)).mean()
            loss = loss_m + 4.0 * loss_h
            has = torch.from_numpy(np.isfinite(samples.tip[idx, 0]))
            if peak_ce_weight > 0 and bool(has.any()):
                logp = torch.log_softmax(out[has, 1].flatten(1), dim=1)
                tgt = h[has, 0].flatten(1)
                tgt = tgt / tgt.sum(dim=1, keepdim=True).clamp_min(1e-6)
                loss = loss + peak_ce_weight * -(tgt * logp).sum(dim=1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            run += float(loss.detach())
            step += 1
        losses.append(run / max(b + 1, 1))
        if log:
            log(f"epoch {ep + 1}/{epochs}: loss {losses[-1]:.4f} ({time.perf_counter() - t0:.0f} s)")
        if step >= total:
            break
    model.eval()
    return model, losses, time.perf_counter() - t0


def calibrate(detector, frames, *, tol_px: float = 3.0) -> tuple[tuple[float, ...], dict]:
    """Fit the confidence map of :func:`ctendo_cli.vision.learned.confidence` on held-out
    ``frames`` (with ``image``, ``tip_uv``, ``width_px``): logistic regression of "the tip is
    within ``tol_px``" (False for every frame without a scope) on the two peaks and the shift.
    Returns the coefficients and the figures on those frames."""
    from scipy.optimize import minimize

    from ctendo_cli.vision import learned

    feats, ys = [], []
    saved = detector.calibration
    detector.calibration = (0.0, 0.0, 0.0, 0.0)
    rows = []
    orig_conf = learned.confidence
    try:
        def capture(pc, pf, sh, coef):
            rows.append((learned._logit(pc), learned._logit(pf), sh))
            return 0.5
        learned.confidence = capture
        for fr in frames:
            rows.clear()
            det = detector.detect(normalise_image(fr.image), width_px=fr.width_px)
            f = rows[0] if rows else (learned._logit(learned.NO_PEAK / 2), learned._logit(1e-3), 0.0)
            ok = bool(fr.has_scope and np.all(np.isfinite(det.uv))
                      and np.linalg.norm(det.uv - fr.tip_uv) <= tol_px)
            feats.append(f)
            ys.append(ok)
    finally:
        learned.confidence = orig_conf
        detector.calibration = saved
    X = np.column_stack([np.asarray(feats, float), np.ones(len(feats))])
    y = np.asarray(ys, float)

    def nll(w):
        z = np.clip(X @ w, -30, 30)
        return float(np.sum(np.logaddexp(0, z) - y * z)) + 1e-3 * float(w @ w)

    res = minimize(nll, np.array(learned.DEFAULT_CALIBRATION), method="L-BFGS-B")
    return tuple(float(v) for v in res.x), {"n_frames": len(y), "n_correct": int(y.sum())}



@dataclass
class TrainResult:
    """What ``ctendo train-tip`` reports and writes into the weights' meta."""

    losses: list[float]
    train_time_s: float
    total_time_s: float
    n_samples: int
    calibration: tuple[float, ...]
    held_out: dict


def train_tip(out_onnx, *, n_frames: int, epochs: int, seed: int, n_heads: int = 6,
              anatomy_seeds=(), ct_paths=(), threads: int = 2, processes: int = 2,
              max_steps: int | None = None, n_calibration: int = 400, init=None, lr: float = LEARNING_RATE,
              peak_ce_weight: float = PEAK_CE_WEIGHT, samples_cache=None, log=None) -> TrainResult:
    """The whole of ``ctendo train-tip``: background volumes, generated frames, training,
    confidence calibration on frames of other seeds, and the ONNX weights (plus a ``.pt``
    checkpoint beside them for fine-tuning with ``init``). ``samples_cache`` (.npz): the
    samples are read from it where it exists, else generated and written to it."""
    from pathlib import Path

    from ctendo_cli.phantom.xray_random import BackgroundBank, RandomXray, default_volumes
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.learned import LearnedDetector
    from ctendo_cli.vision.net import export_onnx, load_weights, save_weights

    t_start = time.perf_counter()
    log = log or (lambda _m: None)
    rng = np.random.default_rng(seed)
    vols = default_volumes(rng, n_heads=n_heads, anatomy_seeds=anatomy_seeds, ct_paths=ct_paths)
    bank = BackgroundBank(vols, rng)
    log(f"{len(bank.drrs)} DRR backgrounds from {len(vols)} volumes")
    gen = RandomXray(bank)
    cfg = load_detect_config({"learned_weights": str(out_onnx)})
    cache = Path(samples_cache) if samples_cache else None
    if cache is not None and cache.is_file():
        with np.load(cache) as z:
            samples = Samples(z["x"], z["mask"], z["tip"])
        log(f"samples read from {cache}")
    else:
        samples = make_samples(gen, n_frames, seed, cfg, processes=processes, log=log)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache, x=samples.x, mask=samples.mask, tip=samples.tip)
    log(f"{len(samples.x)} samples from {n_frames} frames")
    model = load_weights(init)[0] if init else None
    model, losses, t_train = train(samples, epochs=epochs, seed=seed, threads=threads, lr=lr,
                                   max_steps=max_steps, log=log, model=model,
                                   peak_ce_weight=peak_ce_weight)
    out = Path(out_onnx)
    meta = {"n_frames": n_frames, "epochs": epochs, "seed": seed, "n_heads": n_heads,
            "anatomy_seeds": list(anatomy_seeds), "ct": [str(c) for c in ct_paths],
            "init": str(init) if init else None, "lr": lr, "peak_ce_weight": peak_ce_weight,
            "losses": losses, "train_time_s": round(t_train, 1),
            "coarse_scope_px": cfg.coarse_scope_px, "fine_scope_px": cfg.fine_scope_px}
    export_onnx(model, out, meta=meta)
    crng = np.random.default_rng(seed + 7919)  # calibration frames: a stream training never drew
    frames = [gen.frame(crng) for _ in range(n_calibration)]
    det = LearnedDetector(cfg)
    coef, held = calibrate(det, frames)
    meta.update(calibration=list(coef), calibration_frames=held)
    export_onnx(model, out, meta=meta)
    save_weights(model, out.with_suffix(".pt"), meta=meta)
    return TrainResult(losses, t_train, time.perf_counter() - t_start, len(samples.x), coef, held)

