"""Calibrating the ``heatmap`` method's confidence on labelled frames
(``ctendo calibrate-tip-heatmap``), in two stages, both stored in the weights file:

1. the raw heat-map peak is mapped to the fraction of frames at that peak whose tip the
   method finds within :data:`TOLERANCE_PX` of the truth (frames without a scope count as
   misses), by isotonic regression (pool-adjacent-violators): the table
   :class:`~ctendo_cli.vision.heatmap.HeatmapLocator` interpolates;
2. (``path_model``) a logistic model of the same outcome over that confidence and the
   measures of the tube path behind the tip (:mod:`ctendo_cli.vision.tube_path`), fitted by
   L2-regularised maximum likelihood (:func:`fit_logistic`): the weight of each measure comes
   from the labelled frames, not from hand-set thresholds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError

TOLERANCE_PX = 3.0        # a tip this close to the truth is correct (eval-detect's tolerance)
MIN_FRAMES = 50           # fewer labelled frames give no usable table
MAX_KNOTS = 64            # the stored table's length at most (blocks merged evenly beyond it)
L2_PENALTY = 0.01         # the logistic fit's ridge penalty per weight (the bias is free): keeps it finite on separable sets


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


def fit_logistic(x: np.ndarray, y: np.ndarray, *, l2: float = L2_PENALTY) -> np.ndarray:
    """Weights (F + 1,) (the last the bias) of P(y) = sigmoid(w . x + b) over inputs ``x``
    (N, F) and outcomes ``y`` (N,) bool: L2-penalised maximum likelihood (L-BFGS)."""
    from scipy.optimize import minimize

    from ctendo_cli.vision.numeric import sigmoid

    xb = np.column_stack([np.asarray(x, float), np.ones(len(x))])
    yf = np.asarray(y, float)
    pen = np.r_[np.full(xb.shape[1] - 1, l2), 0.0]

    def loss(w):
        z = xb @ w
        p = sigmoid(z)
        return (float(np.sum(np.logaddexp(0.0, z) - yf * z) + np.sum(pen * w * w)),
                xb.T @ (p - yf) + 2.0 * pen * w)

    res = minimize(loss, np.zeros(xb.shape[1]), jac=True, method="L-BFGS-B")
    if not np.all(np.isfinite(res.x)):
        raise CtendoError("the path model's fit did not converge")
    return res.x


def calibrate(locator, frames, *, path_model: bool = True, config=None, log=None) -> dict:
    """The table of ``locator`` (:class:`~ctendo_cli.vision.heatmap.HeatmapLocator`) over
    ``frames``: ``(normalised image (H, W), tip_uv (2,) px or NaN, scope width px)`` each; with
    ``path_model``, also the logistic path model (``table["path_model"]``), its tube
    measures taken with ``config``'s scope and bending length (default: the shipped one)."""
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.heatmap import measure_path
    from ctendo_cli.vision.tube_path import FEATURES

    cfg = config if config is not None else load_detect_config()  # once, not per frame
    peaks, correct, feats = [], [], []
    for k, (img, tip, width) in enumerate(frames):
        t = locator.locate(img, width, path_model=False)
        peaks.append(t.peak)
        correct.append(bool(np.all(np.isfinite(tip))) and float(np.linalg.norm(t.tip_uv - tip)) <= TOLERANCE_PX)
        if path_model:
            feats.append(measure_path(img, width, t, cfg)[1])
        if log is not None and (k + 1) % 500 == 0:
            log(f"calibration: {k + 1} frames")
    table = calibration_table(np.array(peaks), np.array(correct))
    if path_model:
        from ctendo_cli.vision.tube_path import feature_vector

        iso = np.interp(peaks, table["peak"], table["p"])
        x = np.array([feature_vector(c, f) for c, f in zip(iso, feats)])
        table["path_model"] = {"features": list(FEATURES),
                               "weights": [float(v) for v in fit_logistic(x, np.array(correct))]}
    return table


def generator_frames(n: int, seed: int, *, n_heads: int = 2):
    """``n`` calibration frames of the randomised generator (its own stream ``seed``)."""
    from ctendo_cli.phantom.xray_random import BackgroundBank, RandomXray, default_volumes
    from ctendo_cli.vision.preprocess import normalise_image

    rng = np.random.default_rng(seed)
    gen = RandomXray(BackgroundBank(default_volumes(rng, n_heads=n_heads), rng))
    for _ in range(n):
        fr = gen.frame(rng)
        yield normalise_image(1.0 - fr.image if fr.inverted else fr.image), fr.tip_uv, fr.width_px


def write_calibration(path: str | Path, table: dict, *, candidates: int | None = None) -> None:
    """Store ``table`` in the weights file ``path`` (replacing any earlier one), the number of
    ``candidates`` it was fitted with (where given), and the ONNX graphs of its nets
    (:func:`~ctendo_cli.vision.heatmap.onnx_graphs`: weights calibrated here run on ONNX
    Runtime, whatever wrote them)."""
    import torch

    from ctendo_cli.io.artifacts import atomic_path
    from ctendo_cli.vision.heatmap import onnx_graphs

    p = Path(path)
    ck = torch.load(p, map_location="cpu", weights_only=True)
    ck["calibration"] = table
    if candidates is not None:
        ck["scales"]["candidates"] = int(candidates)
    ck["onnx"] = onnx_graphs(ck)
    with atomic_path(p) as tmp:
        torch.save(ck, tmp)


def labelled_frames(path: str | Path, *, pixel_mm: float | None, scope_diameter_mm: float,
                    invert: bool = False, truth: str | Path | None = None):
    """Calibration frames: anything ``detect-tip`` reads, with the truth of
    :func:`~ctendo_cli.vision.frames_io.read_labelled` (``truth``, a tips JSON as ``detect-tip``
    writes it, corrected by hand; else an X-ray frames ``.npz``'s own ``tip_uv`` and
    ``has_scope``), at ``pixel_mm`` or the file's recorded pixel size."""
    from ctendo_cli.vision.frames_io import read_labelled
    from ctendo_cli.vision.preprocess import normalise_image

    p = Path(path)
    frames, tips, _ = read_labelled(p, truth, pixel_sizes=pixel_mm is None)
    for fr, tip in zip(frames, tips):
        mm = pixel_mm if pixel_mm is not None else (fr.pixel.mm if fr.pixel is not None else None)
        if mm is None:
            raise CtendoError("the frames file records no pixel size (pass --pixel-mm)", p)
        try:
            img = normalise_image(fr.image, invert=invert)
        except CtendoError as exc:
            raise CtendoError(f"{fr.source}: {exc.message}", p) from None
        yield img, tip, scope_diameter_mm / mm
