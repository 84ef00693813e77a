"""Training the ``heatmap`` method's two nets (:mod:`ctendo_cli.vision.heatmap`) on the
randomised generator (:mod:`ctendo_cli.phantom.xray_random`) and the C-arm simulator;
``ctendo train-tip-heatmap``.

Each generator frame is normalised as the detector normalises it, then resampled so that the
scope is the nets' width in pixels times a random factor: the factor stands for a pixel size
the user states wrongly (a frame of unknown magnification read at ``detect.toml``'s
``pixel_mm``), so the nets see the scope from ``COARSE_SCOPE_PX / max`` to ``/ min`` of
:data:`SCALE_JITTER` wide. From each frame: :data:`COARSE_CROPS` crops of the coarse input
(one around the tip, one anywhere), and around the tip one fine patch displaced as the coarse
tip's error displaces it. Once the coarse net is trained, its highest peaks on fresh generator
frames give the fine net more patches (:func:`mine_fine_samples`): at the tip, and at the
distractors it mistakes for one, with an empty heat map there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli.vision.heatmap import (COARSE_SCOPE_PX, FINE_PATCH_PX, FINE_SCOPE_PX, HEATMAP_FORMAT, NET_KEYS,
                                       onnx_graphs, patch_at, resample)
from ctendo_cli.vision.unet_train import DEFAULT_LR

SCALE_JITTER = (0.65, 1.5)   # true over assumed scope width, log-uniform (0.42 mm/px assumed, 0.28-0.63 true)
COARSE_CROP_PX = 64          # coarse training crop, input px (32 scope widths)
COARSE_CROPS = 2             # crops per frame: around the tip, anywhere
TIP_CROP_SHIFT = 0.35        # the tip lies within this fraction of the crop from its centre
FINE_SHIFT_WIDTHS = 0.6      # the fine patch's centre off the tip: normal, sigma in scope widths ...
FINE_SHIFT_MAX_WIDTHS = 2.0  # ... at most this far (the coarse tip's error)
FINE_CANDIDATES = 4                     # coarse peaks the fine net judges per frame (and is trained on)
HARD_TIP_WIDTHS = 1.5        # a coarse peak this near the tip (scope widths) is the tip's, farther a false one
COARSE_CHANNELS = (8, 16, 32, 64, 64)   # five levels: a receptive field of ~70 scope widths (a tube from the border)
FINE_CHANNELS = (8, 16, 32)             # the end cap's neighbourhood only


@dataclass
class HeatmapSamples:
    """Coarse crops ``xc`` (N, C, C) float32, masks ``yc`` uint8, tips ``tc`` (N, 2) input px
    (NaN: none in the crop); fine patches ``xf`` (M, P, P), ``yf``, ``tf`` likewise."""

    xc: np.ndarray
    yc: np.ndarray
    tc: np.ndarray
    xf: np.ndarray
    yf: np.ndarray
    tf: np.ndarray


def _origin(centre: float, size: int, c: int) -> int:
    """A ``c`` crop's first index around ``centre`` on an axis of ``size``, inside it where it fits."""
    o = int(round(centre)) - c // 2
    return int(np.clip(o, 0, size - c)) if size >= c else o


def _crop(a: np.ndarray, v0: int, u0: int, c: int) -> np.ndarray:
    """The ``c`` square of ``a`` from (v0, u0); its border replicated where ``a`` is smaller
    (not reflected: a mirrored scope would be a second, unlabelled tip)."""
    h, w = a.shape
    pad = max(0, -v0, -u0, v0 + c - h, u0 + c - w)
    if pad:
        a = np.pad(a, pad, mode="edge")
        v0, u0 = v0 + pad, u0 + pad
    return a[v0:v0 + c, u0:u0 + c]


def _coarse_crop(small: np.ndarray, m_small: np.ndarray, t_small: np.ndarray, centre: np.ndarray, crop_px: int):
    """The ``crop_px`` square of the coarse-scale frame ``small`` (h, w) and its mask around
    ``centre`` (u, v) (inside the frame where it fits), with the tip ``t_small`` (2,) in crop
    px (NaN where there is none or it lies outside): ``(x, y uint8, t)``."""
    h, w = small.shape
    u0, v0 = _origin(centre[0], w, crop_px), _origin(centre[1], h, crop_px)
    t = np.asarray(t_small, float) - [u0, v0]
    if not np.all(np.isfinite(t) & (t >= 0) & (t <= crop_px - 1)):
        t = np.full(2, np.nan)
    return _crop(small, v0, u0, crop_px), _crop(m_small.astype(np.uint8), v0, u0, crop_px), t


def _coarse_input(image: np.ndarray, mask: np.ndarray, tip_uv: np.ndarray, s: float):
    """The frame (H, W) and its scope mask at ``s`` frame px per coarse px, and the tip (2,) in
    that grid's px (NaN stays NaN): ``(small, m_small bool, t_small)``."""
    small = resample(image, s)
    h, w = small.shape
    t_small = (tip_uv + 0.5) / np.array([image.shape[1] / w, image.shape[0] / h]) - 0.5
    return small, resample(mask.astype(np.float32), s) > 0.25, t_small


def _stack_rows(rows, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, y, t)`` rows of ``size`` squares as arrays: x float32 (N, size, size), y uint8,
    t float64 (N, 2); empty arrays of those shapes where there is no row."""
    if not rows:
        return (np.zeros((0, size, size), np.float32), np.zeros((0, size, size), np.uint8), np.zeros((0, 2)))
    return (np.stack([r[0] for r in rows]).astype(np.float32, copy=False),
            np.stack([r[1] for r in rows]).astype(np.uint8, copy=False),
            np.stack([r[2] for r in rows]).astype(np.float64, copy=False))


def frame_samples(rng: np.random.Generator, image: np.ndarray, mask: np.ndarray, tip_uv: np.ndarray,
                  width_px: float, *, coarse_scope_px: float = COARSE_SCOPE_PX,
                  fine_scope_px: float = FINE_SCOPE_PX, fine_patch_px: int = FINE_PATCH_PX,
                  crop_px: int = COARSE_CROP_PX):
    """The coarse crops and the fine patch (or None without a scope) of one normalised frame
    (H, W) whose scope is ``width_px`` wide: ``([(x, y, t)] , (x, y, t) | None)``."""
    j = float(np.exp(rng.uniform(*np.log(SCALE_JITTER))))
    s = width_px / (coarse_scope_px * j)   # frame px per coarse px
    small, m_small, t_small = _coarse_input(image, mask, tip_uv, s)
    h, w = small.shape
    has = bool(np.all(np.isfinite(tip_uv)))
    crops = []
    for k in range(COARSE_CROPS):
        if k == 0 and has:
            centre = t_small + rng.uniform(-TIP_CROP_SHIFT, TIP_CROP_SHIFT, 2) * crop_px
        else:
            centre = rng.uniform([0, 0], [w, h])
        crops.append(_coarse_crop(small, m_small, t_small, centre, crop_px))
    fine = None
    if has:
        f = width_px / (fine_scope_px * j)
        shift = np.clip(rng.normal(0, FINE_SHIFT_WIDTHS, 2), -FINE_SHIFT_MAX_WIDTHS, FINE_SHIFT_MAX_WIDTHS)
        centre = tip_uv + shift * width_px
        c = (fine_patch_px - 1) / 2.0
        x = patch_at(image, centre, f, fine_patch_px)
        y = patch_at(mask.astype(np.float32), centre, f, fine_patch_px) > 0.25
        fine = (x, y.astype(np.uint8), (tip_uv - centre) / f + c)
    return crops, fine


def samples_from(frames, rng: np.random.Generator, *, log=None) -> HeatmapSamples:
    """:class:`HeatmapSamples` from ``frames``, an iterable of ``(normalised image (H, W),
    mask (H, W) bool, tip_uv (2,) px or NaN, scope width px)``."""
    coarse, fine = [], []
    t0 = time.perf_counter()
    for k, (img, mask, tip, width) in enumerate(frames):
        c, f = frame_samples(rng, img, mask, tip, width)
        coarse += c
        if f is not None:
            fine.append(f)
        if log is not None and (k + 1) % 1000 == 0:
            log(f"{k + 1} frames ({time.perf_counter() - t0:.0f} s)")
    return HeatmapSamples(*_stack_rows(coarse, COARSE_CROP_PX), *_stack_rows(fine, FINE_PATCH_PX))


def generator_samples(n_frames: int, seed: int, *, n_heads: int = 4, anatomy_seeds=(), ct_paths=(),
                      log=None) -> HeatmapSamples:
    """:class:`HeatmapSamples` from ``n_frames`` generator frames (backgrounds: ``n_heads``
    procedural heads drawn from ``seed``, the anatomy phantoms of ``anatomy_seeds``, the CTs in
    ``ct_paths``); frames drawn with the scope bright are flipped back (``invert`` handles
    polarity)."""
    from ctendo_cli.phantom.xray_random import BackgroundBank, RandomXray, default_volumes
    from ctendo_cli.vision.preprocess import normalise_image

    rng = np.random.default_rng(seed)
    gen = RandomXray(BackgroundBank(default_volumes(rng, n_heads=n_heads, anatomy_seeds=anatomy_seeds,
                                                    ct_paths=ct_paths), rng))

    def frames():
        for _ in range(n_frames):
            fr = gen.frame(rng)
            yield (normalise_image(1.0 - fr.image if fr.inverted else fr.image), fr.mask, fr.tip_uv,
                   fr.width_px)

    return samples_from(frames(), rng, log=log)


def simulator_samples(pool, n_frames: int, seed: int, *, radius_mm: float, log=None) -> HeatmapSamples:
    """:class:`HeatmapSamples` from ``n_frames`` frames of the project's C-arm simulator over
    ``pool`` (:func:`ctendo_cli.vision.training.simulator_pool`), the closed loop's renderer."""
    from ctendo_cli.vision.preprocess import normalise_image
    from ctendo_cli.vision.training import simulated_frames

    def frames():
        for f in simulated_frames(pool, n_frames, seed, radius_mm=radius_mm):
            yield normalise_image(f.image), f.mask, f.tip_uv, 2 * radius_mm / pool_pixel_mm(pool)

    return samples_from(frames(), np.random.default_rng(seed + 1), log=log)


def simulator_frames(pool, n: int, seed: int, *, radius_mm: float):
    """``n`` labelled frames of the project's C-arm simulator over ``pool``
    (:func:`ctendo_cli.vision.training.simulator_pool`; a tenth without a scope), as
    :func:`ctendo_cli.vision.heatmap_calibrate.calibrate` takes them: ``(normalised image,
    tip_uv (2,) px or NaN, scope width px)``."""
    from ctendo_cli.vision.preprocess import normalise_image
    from ctendo_cli.vision.training import simulated_frames

    width = 2.0 * radius_mm / pool_pixel_mm(pool)
    for f in simulated_frames(pool, n, seed, radius_mm=radius_mm):
        yield normalise_image(f.image), (f.tip_uv if f.has_scope else np.full(2, np.nan)), width


def pool_pixel_mm(pool) -> float:
    """The simulators' pixel size at the isocentre, mm (one C-arm for the whole pool)."""
    return float(pool[0][1].carm.pixel_mm_at_iso)


def save_samples(samples: HeatmapSamples, path: str | Path) -> None:
    """Write ``samples`` as one ``.npz`` (atomically: a cache an interrupted run left is whole)."""
    from ctendo_cli.io.artifacts import atomic_path

    with atomic_path(Path(path)) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **samples.__dict__)


def concat_samples(parts) -> HeatmapSamples:
    """Several :class:`HeatmapSamples` as one."""
    return HeatmapSamples(*(np.concatenate([getattr(z, k) for z in parts]) for k in ("xc", "yc", "tc", "xf", "yf", "tf")))


def load_samples(paths) -> HeatmapSamples:
    """Several :func:`save_samples` files concatenated."""
    return concat_samples([HeatmapSamples(**dict(np.load(p))) for p in paths])


def train_heatmap(samples: HeatmapSamples, out: str | Path, *, epochs: int, seed: int, threads: int = 1,
                  channels=COARSE_CHANNELS, fine_channels=FINE_CHANNELS, max_steps: int | None = None,
                  mine_frames: int = 0, candidates: int = FINE_CANDIDATES, jobs: int = 1, coarse_from=None,
                  init=None, hard_frames: int = 0, fine_epochs: int | None = None, lr: float = DEFAULT_LR,
                  n_heads: int = 4, meta: dict | None = None, log=None):
    """Train the coarse net on ``samples`` (or take it from the weights file ``coarse_from``),
    then the fine net on ``samples``' fine patches plus, with ``mine_frames``, the patches at
    the coarse net's peaks on that many fresh generator frames drawn over ``n_heads``
    procedural heads (:func:`mine_fine_samples`), and save both in one weights file; returns
    ``(coarse report or None, fine report)``.

    ``init``: a weights file whose two nets both start from where it left them (training an
    earlier file on a newer generator), at the learning rate ``lr``. ``hard_frames``: the
    coarse net's hard examples (:func:`mine_coarse_samples`) on that many fresh frames join its
    samples; they are mined with ``init``'s coarse net, or, from scratch, with the net trained
    ``epochs`` on ``samples`` alone, which then trains ``epochs`` more with them. ``fine_epochs``:
    the fine net's (default ``epochs``)."""
    import torch

    from ctendo_cli.io.artifacts import atomic_path
    from ctendo_cli.vision.unet import load_checkpoint
    from ctendo_cli.vision.unet_train import train_unet

    def load(path, key):
        return load_checkpoint(path, HEATMAP_FORMAT, what="tip heat-map", train_hint="ctendo train-tip-heatmap",
                               key=key, fold=False)[1]

    start_c, start_f = load(init, NET_KEYS) if init is not None else (None, None)
    rep_c = None
    if coarse_from is not None:
        coarse = load(coarse_from, "coarse")
    else:
        xc, yc, tc = samples.xc, samples.yc, samples.tc
        if hard_frames and start_c is None:
            start_c, _ = train_unet(xc, yc, tc, epochs=epochs, seed=seed, threads=threads, lr=lr, channels=channels,
                                    crop_px=None, max_steps=max_steps, log=log)
        if hard_frames:
            hx, hy, ht = mine_coarse_samples(start_c, hard_frames, seed + 3, jobs=jobs, n_heads=n_heads, log=log)
            xc, yc, tc = np.concatenate([xc, hx]), np.concatenate([yc, hy]), np.concatenate([tc, ht])
        coarse, rep_c = train_unet(xc, yc, tc, epochs=epochs, seed=seed, threads=threads, lr=lr, channels=channels,
                                   crop_px=None, max_steps=max_steps, model=start_c, log=log)
    xf, yf, tf = samples.xf, samples.yf, samples.tf
    if mine_frames:
        mx, my, mt = mine_fine_samples(coarse, mine_frames, seed + 2, candidates=candidates, jobs=jobs,
                                       n_heads=n_heads, log=log)
        xf, yf, tf = np.concatenate([xf, mx]), np.concatenate([yf, my]), np.concatenate([tf, mt])
    fine, rep_f = train_unet(xf, yf, tf, epochs=epochs if fine_epochs is None else fine_epochs, seed=seed + 1,
                             threads=threads, lr=lr, channels=fine_channels, crop_px=None, max_steps=max_steps,
                             model=start_f, log=log)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ck = {"format": HEATMAP_FORMAT, "coarse": _net_state(coarse), "fine": _net_state(fine),
          "scales": {"coarse_scope_px": COARSE_SCOPE_PX, "fine_scope_px": FINE_SCOPE_PX,
                     "fine_patch_px": FINE_PATCH_PX, "candidates": candidates if mine_frames else 1},
          "meta": dict(meta or {}, coarse_loss=rep_c.losses if rep_c else None, fine_loss=rep_f.losses,
                       train_s=(rep_c.time_s if rep_c else 0.0) + rep_f.time_s,
                       mine_frames=mine_frames, fine_patches=len(xf))}
    ck["onnx"] = onnx_graphs(ck)  # the graphs of the nets as the detector loads them
    with atomic_path(out) as tmp:
        torch.save(ck, tmp)
    return rep_c, rep_f


def _net_state(m) -> dict:
    return {"channels": list(m.channels), "out_channels": int(m.out_channels), "state_dict": m.state_dict()}


def _mining_frames(n: int, seed: int, coarse_state: dict, n_heads: int):
    """The miners' common part, in a worker process (one thread): ``(locator, frames)``, a
    :class:`~ctendo_cli.vision.heatmap.HeatmapLocator` running the coarse net of
    ``coarse_state`` (no fine net), and a generator of ``n`` fresh generator frames of stream
    ``seed`` as ``(frame, normalised image, scale jitter)`` (the jitter as :data:`SCALE_JITTER`
    draws it: true over assumed scope width)."""
    import cv2
    import torch

    from ctendo_cli.phantom.xray_random import BackgroundBank, RandomXray, default_volumes
    from ctendo_cli.vision.heatmap import HeatmapLocator
    from ctendo_cli.vision.preprocess import normalise_image
    from ctendo_cli.vision.unet import model_from_state

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    loc = HeatmapLocator(model_from_state(coarse_state), None)
    rng = np.random.default_rng(seed)
    gen = RandomXray(BackgroundBank(default_volumes(rng, n_heads=n_heads), rng))

    def frames():
        for _ in range(n):
            fr = gen.frame(rng)
            img = normalise_image(1.0 - fr.image if fr.inverted else fr.image)
            yield fr, img, float(np.exp(rng.uniform(*np.log(SCALE_JITTER))))

    return loc, frames(), rng


def _mine_job(args):
    """Patches at the coarse net's ``candidates`` highest peaks in ``n`` generator frames, at
    ``scope_px`` and ``patch_px``: ``(x, y, t)`` lists, ``t`` the tip in patch px where it lies
    in the patch, else NaN."""
    n, seed, coarse_state, candidates, n_heads, scope_px, patch_px = args
    from ctendo_cli.vision.heatmap import local_peaks

    loc, frames, _ = _mining_frames(n, seed, coarse_state, n_heads)
    rows = []
    c = (patch_px - 1) / 2.0
    for fr, img, j in frames:
        width = fr.width_px / j          # the width the detector assumes
        heat, _, (s_u, s_v) = loc.coarse_maps(img, width)
        f = width / scope_px
        for v, u in local_peaks(heat, candidates):
            centre = np.array([(u + 0.5) * s_u - 0.5, (v + 0.5) * s_v - 0.5])
            t = (fr.tip_uv - centre) / f + c
            if not (np.all(np.isfinite(t)) and np.all((t >= 0) & (t <= patch_px - 1))):
                t = np.full(2, np.nan)
            rows.append((patch_at(img, centre, f, patch_px),
                         (patch_at(fr.mask.astype(np.float32), centre, f, patch_px) > 0.25).astype(np.uint8), t))
    return rows


def outranking_peaks(peaks_vu, tip_uv: np.ndarray, near_px: float) -> list[tuple[int, int]]:
    """The peaks ``(v, u)`` (highest first) that rank above the tip's own, the first within
    ``near_px`` of ``tip_uv`` (2,) (same px): all of them where none is the tip's or the tip is
    NaN (no scope); as ``(u, v)``."""
    out = []
    for v, u in peaks_vu:
        if np.all(np.isfinite(tip_uv)) and np.hypot(u - tip_uv[0], v - tip_uv[1]) <= near_px:
            break
        out.append((u, v))
    return out


def _mine_coarse_job(args):
    """Coarse crops at the coarse net's false peaks in ``n`` generator frames: in each frame
    (at a jittered scale, as :func:`frame_samples` draws it) the peaks, of the ``peaks``
    highest, that rank above the tip's own (all of them where the tip is not among them or the
    frame has no scope), and the tip where a false peak outranks it: ``(x, y, t)`` rows and the
    number of frames whose highest peak was not the tip."""
    n, seed, coarse_state, peaks, n_heads, crop_px = args
    from ctendo_cli.vision.heatmap import local_peaks
    from ctendo_cli.vision.numeric import sigmoid

    loc, frames, rng = _mining_frames(n, seed, coarse_state, n_heads)
    rows, missed = [], 0
    for fr, img, j in frames:
        s = fr.width_px / (COARSE_SCOPE_PX * j)   # frame px per coarse px, as frame_samples draws it
        small, m_small, t_small = _coarse_input(img, fr.mask, fr.tip_uv, s)
        heat = sigmoid(loc.coarse(small[None, None])[0, 1])
        false = outranking_peaks(local_peaks(heat, peaks), t_small, HARD_TIP_WIDTHS * COARSE_SCOPE_PX)
        for u, v in false:
            centre = np.array([u, v], float) + rng.uniform(-TIP_CROP_SHIFT, TIP_CROP_SHIFT, 2) * crop_px
            rows.append(_coarse_crop(small, m_small, t_small, centre, crop_px))
        if false and np.all(np.isfinite(t_small)):
            missed += 1
            centre = t_small + rng.uniform(-TIP_CROP_SHIFT, TIP_CROP_SHIFT, 2) * crop_px
            rows.append(_coarse_crop(small, m_small, t_small, centre, crop_px))
    return rows, missed


def mine_coarse_samples(coarse, n_frames: int, seed: int, *, peaks: int = FINE_CANDIDATES, jobs: int = 1,
                        n_heads: int = 4, log=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, y, t)`` coarse crops (:data:`COARSE_CROP_PX`) where the trained ``coarse`` net
    ranks a distractor above the tip, or finds one in a frame without a scope, on
    ``n_frames`` fresh generator frames (its own stream ``seed``; :func:`_mine_coarse_job`):
    the coarse net's hard negatives, and its hard positives (the tips they outrank)."""
    parts = _in_processes(_mine_coarse_job, n_frames, seed, jobs,
                          (_net_state(coarse), peaks, n_heads, COARSE_CROP_PX))
    rows = [r for p, _ in parts for r in p]
    if log is not None:
        log(f"mined {len(rows)} coarse crops on {n_frames} frames (a distractor above the tip in "
            f"{sum(m for _, m in parts)})")
    return _stack_rows(rows, COARSE_CROP_PX)


def mine_patches(coarse, n_frames: int, seed: int, *, scope_px: float, patch_px: int,
                 candidates: int = FINE_CANDIDATES, jobs: int = 1, n_heads: int = 4
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, y, t)``: :func:`_mine_job`'s patches over ``n_frames`` fresh generator frames (its
    own stream ``seed``), split over ``jobs`` processes."""
    parts = _in_processes(_mine_job, n_frames, seed, jobs,
                          (_net_state(coarse), candidates, n_heads, scope_px, patch_px))
    return _stack_rows([r for p in parts for r in p], patch_px)


def mine_fine_samples(coarse, n_frames: int, seed: int, *, candidates: int = FINE_CANDIDATES, jobs: int = 1,
                      n_heads: int = 4, log=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, y, t)`` fine patches where the trained ``coarse`` net peaks on ``n_frames`` fresh
    generator frames (its own stream ``seed``): the distractors it mistakes for a tip become
    the fine net's negatives (no tip in the patch: an empty heat map), a peak at the tip a
    positive."""
    x, y, t = mine_patches(coarse, n_frames, seed, scope_px=FINE_SCOPE_PX, patch_px=FINE_PATCH_PX,
                           candidates=candidates, jobs=jobs, n_heads=n_heads)
    if log is not None:
        log(f"mined {len(x)} fine patches on {n_frames} frames ({int(np.isfinite(t[:, 0]).sum())} hold the tip)")
    return x, y, t


def _generator_job(args) -> HeatmapSamples:
    n, seed, n_heads, ct_paths = args
    import cv2

    cv2.setNumThreads(1)
    return generator_samples(n, seed, n_heads=n_heads, ct_paths=ct_paths)


def generator_samples_parallel(n_frames: int, seed: int, *, jobs: int = 1, n_heads: int = 4, ct_paths=(),
                               log=None) -> HeatmapSamples:
    """:func:`generator_samples` split over ``jobs`` processes, each with its own stream
    (child seeds of ``seed``) and its own background bank; the same for the same ``jobs``."""
    if jobs <= 1:
        return generator_samples(n_frames, seed, n_heads=n_heads, ct_paths=tuple(ct_paths), log=log)
    parts = _in_processes(_generator_job, n_frames, seed, jobs, (n_heads, tuple(ct_paths)))
    if log is not None:
        log(f"generator: {n_frames} frames in {len(parts)} processes")
    return concat_samples(parts)


def _in_processes(job, n_frames: int, seed: int, jobs: int, extra: tuple) -> list:
    """``job((n, seed_k, *extra))`` over ``jobs`` shares of ``n_frames``, each with its own
    child seed of ``seed`` (the same results for the same ``jobs``), in spawned processes
    where there is more than one share."""
    import multiprocessing as mp

    seeds = [int(q.generate_state(1)[0]) for q in np.random.SeedSequence(seed).spawn(max(jobs, 1))]
    sizes = [n_frames // len(seeds) + (k < n_frames % len(seeds)) for k in range(len(seeds))]
    args = [(n, q, *extra) for n, q in zip(sizes, seeds) if n]
    if len(args) == 1:
        return [job(args[0])]
    with mp.get_context("spawn").Pool(len(args)) as pool:
        return pool.map(job, args)
