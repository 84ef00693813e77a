"""Calibrating the ``heatmap`` method's confidence on labelled frames
(``ctendo calibrate-tip-heatmap``): the coarse heat map's raw peak is mapped to the fraction of
frames at that peak whose tip the method finds within :data:`TOLERANCE_PX` of the truth
(frames without a scope count as misses), by isotonic regression (pool-adjacent-violators), and
the table is stored in the weights file (:class:`~ctendo_cli.vision.heatmap.HeatmapLocator`
interpolates it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError

TOLERANCE_PX = 3.0        # a tip this close to the truth is correct (eval-detect's tolerance)
MIN_FRAMES = 50           # fewer labelled frames give no usable table
MAX_KNOTS = 64            # the stored table's length at most (blocks merged evenly beyond it)


def isotonic(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The non-decreasing least-squares fit of ``y`` (N,) on ``x`` (N,): ``(knots x (K,),
    values (K,))``, one knot per pooled block at its mean ``x`` (pool-adjacent-violators)."""
    order = np.argsort(x, kind="stable")
    xs, ys = np.asarray(x, float)[order], np.asarray(y, float)[order]
    blocks: list[list[float]] = []  # [sum y, count, sum x]
    for xi, yi in zip(xs, ys):
        blocks.append([yi, 1.0, xi])
        while len(blocks) > 1 and blocks[-2][0] / blocks[-2][1] >= blocks[-1][0] / blocks[-1][1]:
            s, n, sx = blocks.pop()
            blocks[-1][0] += s
            blocks[-1][1] += n
            blocks[-1][2] += sx
    b = np.array(blocks)
    return b[:, 2] / b[:, 1], b[:, 0] / b[:, 1]


def calibration_table(peaks: np.ndarray, correct: np.ndarray) -> dict:
    """``{"peak": [...], "p": [...], "n": N}`` from raw peaks (N,) and correctness (N,) bool."""
    peaks, correct = np.asarray(peaks, float), np.asarray(correct, bool)
    if len(peaks) < MIN_FRAMES:
        raise CtendoError(f"calibration needs at least {MIN_FRAMES} labelled frames, got {len(peaks)}")
    kx, ky = isotonic(peaks, correct.astype(float))
    if len(kx) > MAX_KNOTS:
        idx = np.unique(np.linspace(0, len(kx) - 1, MAX_KNOTS).round().astype(int))
        kx, ky = kx[idx], ky[idx]
    return {"peak": [float(v) for v in kx], "p": [float(v) for v in ky], "n": int(len(peaks)),
            "tolerance_px": TOLERANCE_PX}


def calibrate(locator, frames, *, log=None) -> dict:
    """The table of ``locator`` (:class:`~ctendo_cli.vision.heatmap.HeatmapLocator`) over
    ``frames``: ``(normalised image (H, W), tip_uv (2,) px or NaN, scope width px)`` each."""
    peaks, correct = [], []
    for k, (img, tip, width) in enumerate(frames):
        t = locator.locate(img, width)
        peaks.append(t.peak)
        correct.append(bool(np.all(np.isfinite(tip))) and float(np.linalg.norm(t.tip_uv - tip)) <= TOLERANCE_PX)
        if log is not None and (k + 1) % 500 == 0:
            log(f"calibration: {k + 1} frames")
    return calibration_table(np.array(peaks), np.array(correct))


def generator_frames(n: int, seed: int, *, n_heads: int = 2):
    """``n`` calibration frames of the randomised generator (its own stream ``seed``)."""
    from ctendo_cli.phantom.xray_random import BackgroundBank, RandomXray, default_volumes
    from ctendo_cli.vision.preprocess import normalise_image

    rng = np.random.default_rng(seed)
    gen = RandomXray(BackgroundBank(default_volumes(rng, n_heads=n_heads), rng))
    for _ in range(n):
        fr = gen.frame(rng)
        yield normalise_image(1.0 - fr.image if fr.inverted else fr.image), fr.tip_uv, fr.width_px


def write_calibration(path: str | Path, table: dict) -> None:
    """Store ``table`` in the weights file ``path`` (replacing any earlier one)."""
    import torch

    from ctendo_cli.io.artifacts import atomic_path

    p = Path(path)
    ck = torch.load(p, map_location="cpu", weights_only=True)
    ck["calibration"] = table
    with atomic_path(p) as tmp:
        torch.save(ck, tmp)


def labelled_frames(path: str | Path, *, pixel_mm: float | None, scope_diameter_mm: float,
                    invert: bool = False):
    """Calibration frames from an X-ray frames ``.npz`` with truth (``ctendo simulate xray``'s
    ``images``, ``tip_uv``, ``has_scope``), at ``pixel_mm`` or the file's recorded pixel size."""
    from ctendo_cli.io.artifacts import XRAY_FRAMES, finite_array, read_npz
    from ctendo_cli.vision.frames_io import read_frames
    from ctendo_cli.vision.preprocess import normalise_image

    p = Path(path)
    frames = read_frames(p, pixel_sizes=pixel_mm is None)
    art = read_npz(p, XRAY_FRAMES)
    tips = finite_array(p, "tip_uv", np.where(np.asarray(art["has_scope"], bool)[:, None],
                                              art["tip_uv"], 0.0), shape=(len(frames), 2))
    for fr, tip, has in zip(frames, tips, np.asarray(art["has_scope"], bool)):
        mm = pixel_mm if pixel_mm is not None else (fr.pixel.mm if fr.pixel is not None else None)
        if mm is None:
            raise CtendoError("the frames file records no pixel size (pass --pixel-mm)", p)
        try:
            img = normalise_image(fr.image, invert=invert)
        except CtendoError as exc:
            raise CtendoError(f"{fr.source}: {exc.message}", p) from None
        yield img, tip if has else np.full(2, np.nan), scope_diameter_mm / mm
