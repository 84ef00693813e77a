"""The classic tip detector: a ridge filter, a minimal path from the border, the path's end.

1. The frame is rescaled so that the scope is ``analysis_scope_px`` wide.
2. A two-scale Hessian ridge filter for dark tubes (scale-normalised ``sigma^2 (l1 - |l2|)``,
   the larger eigenvalue across the tube, the smaller along it; cv2 derivatives, as
   ``skimage.filters.sato`` would but ~50x faster), weighted by the balance of the contrast
   against the two sides (an edge or a rim has one side only) and divided by each scale's
   robust noise level: ``r`` is a signal-to-noise ratio.
3. ``skimage.graph.MCP_Geometric`` over ``1 / (floor + r / 2 min_snr)`` from the border pixels
   (of the frame, or of the non-collimated region) with a strong ridge; the ends of the
   minimal-path tree on the ridge are candidate tips. Each candidate's path is cut where its
   response drops below a fraction of the response just behind and stays there.
4. On the full-resolution frame, profiles across the shaft give its half-contrast width and
   centre; the profile along the axis gives the half-contrast edge of the end cap. The tip (the
   centre of the hemispherical cap) lies half the measured width inside that edge: both are
   where the tube's chord falls to half, so blur, gamma and saturation shift them alike.
5. The confidence is the smallest of ramps over the path's SNR, length, width ratio, side
   balance and end contrast; each ramp crosses 0.5 at its threshold.

Every length is in units of the scope's width (``width_px``, full-resolution pixels).
"""

from __future__ import annotations

import time
from functools import lru_cache

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
from skimage.graph import MCP_Geometric

from ctendo_cli.vision.config import ClassicConfig
from ctendo_cli.vision.preprocess import rescale, to_full_px
from ctendo_cli.vision.types import TipDetection


DEBUG = None


def _ramp(x: float, threshold: float, width: float) -> float:
    """0 at ``threshold - width``, 0.5 at ``threshold``, 1 at ``threshold + width``."""
    return float(np.clip(0.5 + 0.5 * (x - threshold) / width, 0.0, 1.0))


def _hessian_line(small: np.ndarray, sg: float):
    """Smoothed frame, scale-normalised line response ``sg^2 (l1 - |l2|)`` and ``d2 f``."""
    g = cv2.GaussianBlur(small, (0, 0), sg, borderType=cv2.BORDER_REFLECT)
    dxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3, borderType=cv2.BORDER_REFLECT) * 0.25
    dyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3, borderType=cv2.BORDER_REFLECT) * 0.25
    dxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3, borderType=cv2.BORDER_REFLECT) * 0.25
    d = np.sqrt((dxx - dyy) ** 2 + 4.0 * dxy * dxy) + np.float32(1e-12)
    line = (sg * sg) * (0.5 * (dxx + dyy + d) - 0.5 * np.abs(dxx + dyy - d))
    return g, line, dxx - dyy, dxy, d


@lru_cache(maxsize=32)
def _noise_gain(sg: float) -> float:
    """Robust std of the line response to unit white noise at scale ``sg`` (computed once)."""
    noise = np.random.default_rng(0).standard_normal((128, 128)).astype(np.float32)
    line = _hessian_line(noise, sg)[1][16:-16, 16:-16]
    return float(1.4826 * np.median(np.abs(line - np.median(line))))


def pixel_noise(small: np.ndarray, cfg: ClassicConfig) -> float:
    """The frame's noise std (Immerkaer's Laplacian-difference kernel, robust: a median over
    the pixels that are not clipped, so texture and flat saturated areas hardly count)."""
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32) / 6.0
    e = np.abs(cv2.filter2D(small, -1, k, borderType=cv2.BORDER_REFLECT))
    ok = (small > cfg.saturated_level) & (small < 1.0 - cfg.saturated_level)
    vals = e[ok] if ok.sum() > 0.05 * ok.size else e.ravel()
    return float(1.4826 * np.median(vals)) + 1e-5


def ridge_response(small: np.ndarray, cfg: ClassicConfig) -> tuple[np.ndarray, ...]:
    """Dark-tube response of the analysis-scale frame: ``(snr, relative, cos 2t, sin 2t)``, the
    response in units of its noise level, over the local brightness (the scope's contrast where
    the display clips it to black beside dark bone), and the doubled angle ``t`` of the
    across-tube direction at the strongest scale."""
    w = cfg.analysis_scope_px
    h_, w_ = small.shape
    xx, yy = np.meshgrid(np.arange(w_, dtype=np.float32), np.arange(h_, dtype=np.float32))
    out, rel = np.zeros_like(small), np.zeros_like(small)
    c2o, s2o = np.ones_like(small), np.zeros_like(small)
    local = cv2.GaussianBlur(small, (0, 0), cfg.side_offset * w) + np.float32(cfg.brightness_floor)
    sigma_n = pixel_noise(small, cfg)
    off = np.float32(cfg.side_offset * w)
    for s in cfg.ridge_sigmas:
        sg = float(s * w)
        g, line, dd, dxy, d = _hessian_line(small, sg)
        # Side balance: contrast against the two sides, along the eigenvector of l1.
        c2, s2 = dd / d, 2.0 * dxy / d
        nx = off * np.sqrt(np.clip(0.5 * (1.0 + c2), 0.0, 1.0))
        ny = off * np.copysign(np.sqrt(np.clip(0.5 * (1.0 - c2), 0.0, 1.0)), dxy)
        a = cv2.remap(g, xx + nx, yy + ny, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT) - g
        b = cv2.remap(g, xx - nx, yy - ny, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT) - g
        bal = np.clip(np.minimum(a, b) / np.maximum(np.maximum(a, b), 1e-6), 0.0, 1.0)
        resp = np.maximum(line, 0.0) * bal
        snr = resp * np.float32(1.0 / (sigma_n * _noise_gain(round(sg, 3))))
        better = snr > out
        out[better], c2o[better], s2o[better] = snr[better], c2[better], s2[better]
        np.maximum(rel, resp / local, out=rel)
    return out, rel, c2o, s2o


def _seed_band(small: np.ndarray, cfg: ClassicConfig) -> np.ndarray:
    """Pixels near the border of the frame or of a dark collimator band (analysis scale)."""
    w = cfg.analysis_scope_px
    band = max(1, int(round(cfg.seed_band * w)))
    valid = np.ones(small.shape, np.uint8)
    dark = (small <= cfg.saturated_level).astype(np.uint8)
    k = max(3, int(round(cfg.collimator_width * w)) | 1)
    coll = cv2.morphologyEx(dark, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    if coll.any():
        valid = (1 - coll).astype(np.uint8)
    inner = cv2.erode(valid, np.ones((2 * band + 1, 2 * band + 1), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (valid > 0) & (inner == 0)


def _endness(r3: np.ndarray, c2: np.ndarray, s2: np.ndarray, reach: float) -> np.ndarray:
    """How much the ridge ends at each pixel: ``(min(here, behind) - ahead) / here`` along the
    tube, either way round; the response ahead and behind counts by its alignment."""
    h_, w_ = r3.shape
    xx, yy = np.meshgrid(np.arange(w_, dtype=np.float32), np.arange(h_, dtype=np.float32))
    # Along-tube direction e = (-n_y, n_x), n the across-tube direction.
    ex = -reach * np.copysign(np.sqrt(np.clip(0.5 * (1.0 - c2), 0.0, 1.0)), s2)
    ey = reach * np.sqrt(np.clip(0.5 * (1.0 + c2), 0.0, 1.0))
    side = []
    for sgn in (1.0, -1.0):
        mx, my = xx + sgn * ex, yy + sgn * ey
        rf, cf, sf = (cv2.remap(m, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                      for m in (r3, c2, s2))
        side.append(rf * np.sqrt(np.clip(0.5 * (1.0 + c2 * cf + s2 * sf), 0.0, 1.0)))
    fwd, bwd = side
    e = np.maximum(np.minimum(r3, bwd) - fwd, np.minimum(r3, fwd) - bwd)
    return e / np.maximum(r3, 1e-6)


def _trace(image: np.ndarray, r: np.ndarray, rel: np.ndarray, c2: np.ndarray, s2: np.ndarray,
           band: np.ndarray, factor: float, width_px: float, cfg: ClassicConfig,
           prior_uv: np.ndarray | None) -> TipDetection:
    """Minimal paths over ``r`` (analysis scale) from ``band`` to the ridge's ends; the best
    end, refined on ``image``."""
    w = cfg.analysis_scope_px
    strong = r >= cfg.min_snr
    seeds = np.argwhere(band & (r >= 2.0 * cfg.min_snr))
    if len(seeds) == 0:
        return TipDetection.none("no ridge reaches the border")
    gap = max(1, int(round(cfg.gap_bridge * w)))
    support = cv2.dilate(strong.astype(np.uint8), np.ones((2 * gap + 1, 2 * gap + 1), np.uint8)) > 0
    cost = np.where(support, 1.0 / (cfg.path_cost_floor + np.clip(r / (2.0 * cfg.min_snr), 0.0, 1.0)),
                    np.inf)
    mcp = MCP_Geometric(cost, fully_connected=True)
    cum, _ = mcp.find_costs(seeds)
    # The path wanders across the ridge's width: read the response as its 3 x 3 maximum.
    r3 = cv2.dilate(r, np.ones((3, 3), np.uint8))
    e = _endness(r3, c2, s2, cfg.end_reach * w)
    score = np.where((r >= 2.0 * cfg.min_snr) & (e >= cfg.min_endness) & np.isfinite(cum),
                     e * np.log1p(r), 0.0).astype(np.float32)
    k = max(3, int(round(cfg.leaf_window * w)) | 1)
    cands = np.argwhere((score > 0) & (score >= cv2.dilate(score, np.ones((k, k), np.uint8))))
    if len(cands) == 0:
        return TipDetection.none("no ridge end reached from the border")
    cands = cands[np.argsort(-score[cands[:, 0], cands[:, 1]])[: cfg.candidates]]
    paths = []
    for cand in cands:
        full = np.asarray(mcp.traceback(tuple(cand)), dtype=float)
        ij = full.astype(int)
        rp = r3[ij[:, 0], ij[:, 1]]
        last = _cut(rp, cfg)
        if last >= 1:
            paths.append((full[: last + 1], rp[: last + 1]))
    best, best_key = None, -np.inf
    for i, (path, rp) in enumerate(paths):
        end = path[-1]
        if any(np.hypot(*(end - other[0][-1])) < w for other in paths[:i]):
            continue
        # An end that another path runs on past, as strongly, is a point of the scope.
        if any(_runs_past(end, *other, cfg) for k, other in enumerate(paths) if k != i):
            continue
        det, depth = _refine(image, path, float(np.median(rp)), factor, width_px, cfg)
        key = det.confidence + cfg.depth_weight * depth
        if prior_uv is not None and np.all(np.isfinite(det.uv)):
            d = np.hypot(*(det.uv - np.asarray(prior_uv, float))) / (cfg.prior_sigma * width_px)
            key *= 0.5 + 0.5 * np.exp(-0.5 * d * d)
        if key > best_key:
            best, best_key = det, key
    return best if best is not None else TipDetection.none("no path with a ridge end")


def _runs_past(end: np.ndarray, path: np.ndarray, rp: np.ndarray, cfg: ClassicConfig) -> bool:
    """Whether ``path`` passes within a width of ``end`` and goes on past it, for two widths,
    at least ``ridge_end_fraction`` as strongly as over the two widths before."""
    w = cfg.analysis_scope_px
    d = np.hypot(*(path - end).T)
    i = int(np.argmin(d))
    n = int(round(2.0 * w))
    if d[i] > w or len(path) - i <= n:
        return False
    return bool(np.median(rp[i + 1:i + 1 + n]) >= cfg.ridge_end_fraction * np.median(rp[max(0, i - n):i + 1]))


def _cut(rp: np.ndarray, cfg: ClassicConfig) -> int:
    """Index of the path's last point before its response stays below ``min_snr`` for
    ``end_gap`` widths (the ridge is gone: the scope ended); -1 if none."""
    n = len(rp)
    g = max(1, int(round(cfg.end_gap * cfg.analysis_scope_px)))
    below = rp < cfg.min_snr
    run = np.convolve(below.astype(int), np.ones(g, int), mode="full")[g - 1:]  # below[i:i+g]
    stop = np.flatnonzero((run >= np.minimum(g, n - np.arange(n))) & below)
    return int(stop[0] - 1) if len(stop) else n - 1


def _profile(image: np.ndarray, p: np.ndarray, along: np.ndarray, across: np.ndarray,
             t: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """Mean intensity at ``p + t along`` over lines offset by ``spread`` (px) ``across``."""
    pts = p[None, None, :] + t[None, :, None] * along + spread[:, None, None] * across
    v = map_coordinates(image, [pts[..., 1].ravel(), pts[..., 0].ravel()], order=1, mode="nearest")
    return v.reshape(len(spread), len(t)).mean(axis=0)


def _half_crossing(prof: np.ndarray, t: np.ndarray, i0: int, level: float) -> float:
    """First ``t`` past index ``i0`` where ``prof`` rises above ``level`` (linear interpolation)."""
    above = np.flatnonzero(prof[i0:] >= level)
    if len(above) == 0:
        return float(t[-1])
    j = i0 + above[0]
    if j == 0:
        return float(t[0])
    a, b = prof[j - 1], prof[j]
    return float(t[j - 1] + (t[j] - t[j - 1]) * np.clip((level - a) / max(b - a, 1e-9), 0.0, 1.0))


def _refine(image: np.ndarray, path: np.ndarray, snr: float, factor: float, width_px: float,
            cfg: ClassicConfig) -> TipDetection:
    """The tip on the full-resolution frame from a cut path (rows, cols at analysis scale)."""
    W = width_px
    uv = to_full_px(path[:, ::-1], factor)  # (n, 2) u, v full-res, seed -> end
    seg = np.hypot(*np.diff(uv, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = s[-1]
    if length < 0.5 * W:
        return TipDetection.none("path too short"), 0.0
    t = np.arange(-cfg.profile_reach, cfg.profile_reach + 1e-9, 0.1) * W
    spread = np.linspace(-0.1, 0.1, 3) * W
    centres, widths, bals, depths = [], [], [], []
    for back in cfg.stations:
        sb = length - back * W
        if sb < 0:
            continue
        p = np.array([np.interp(sb, s, uv[:, 0]), np.interp(sb, s, uv[:, 1])])
        q = np.array([np.interp(sb + 0.5 * W, s, uv[:, 0]), np.interp(sb + 0.5 * W, s, uv[:, 1])])
        o = np.array([np.interp(sb - 0.5 * W, s, uv[:, 0]), np.interp(sb - 0.5 * W, s, uv[:, 1])])
        along = (q - o) / max(np.hypot(*(q - o)), 1e-9)
        across = np.array([-along[1], along[0]])
        prof = _profile(image, p, across, along, t, spread)
        ic = np.flatnonzero(np.abs(t) <= 0.5 * W)
        i0 = ic[np.argmin(prof[ic])]
        c = prof[i0]
        sides = [np.median(prof[(t * sgn >= cfg.side_offset * W)]) for sgn in (-1, 1)]
        lo, hi = sorted(b - c for b in sides)
        bals.append(lo / max(hi, 1e-6))
        depths.append(0.5 * (lo + hi))
        # Half-contrast crossings on each side of the darkest point.
        plus = _half_crossing(prof, t, i0, 0.5 * (c + sides[1]))
        minus = -_half_crossing(prof[::-1], -t[::-1], len(t) - 1 - i0, 0.5 * (c + sides[0]))
        widths.append(plus - minus)
        centres.append(p + 0.5 * (plus + minus) * across)
    if not widths:
        return TipDetection.none("path too short"), 0.0
    fwhm = float(np.median(widths))
    centres = np.array(centres)
    end = uv[-1]
    if len(centres) >= 2:
        axis = centres[0] - centres[-1]
    else:
        axis = end - centres[0]
    axis = axis / max(np.hypot(*axis), 1e-9)
    p0 = centres[0]
    across = np.array([-axis[1], axis[0]])
    ta = np.arange(-0.5, cfg.stations[0] + cfg.profile_reach + 1e-9, 0.1) * W
    prof = _profile(image, p0, axis, across, ta, spread * cfg.axis_spread)
    shaft = float(np.median(prof[np.abs(ta) <= 0.3 * W]))
    t_end = np.hypot(*(end - p0))
    bg = float(np.median(prof[(ta >= t_end + 0.5 * W) & (ta <= t_end + 1.5 * W)]))
    cross = t_end
    for _ in range(2):
        i0 = int(np.searchsorted(ta, 0.0))
        cross = _half_crossing(prof, ta, i0, 0.5 * (shaft + bg))
        sel = (ta >= cross + cfg.bg_start * W) & (ta <= cross + (cfg.bg_start + 1.0) * W)
        if sel.any():
            bg = float(np.median(prof[sel]))
    tip = p0 + (cross - cfg.cap_offset * 0.5 * fwhm) * axis
    # Acceptance: each ramp is 0.5 at its threshold.
    lo_w, hi_w = cfg.width_ratio
    ratio = fwhm / (0.866 * W)
    end_ratio = (bg - shaft) / max(float(np.median(depths)), 1e-6)
    ramps = {
        "snr": _ramp(snr, cfg.min_snr * 2.0, cfg.min_snr),
        "length": _ramp(length / W, cfg.min_path_widths, 0.5 * cfg.min_path_widths),
        "width": min(_ramp(ratio, lo_w, 0.2 * lo_w), _ramp(-ratio, -hi_w, 0.2 * hi_w)),
        "balance": _ramp(float(np.median(bals)), cfg.min_balance, 0.5 * cfg.min_balance),
        "end": _ramp(end_ratio, cfg.min_end_ratio, 0.5 * cfg.min_end_ratio),
    }
    conf = min(ramps.values())
    if DEBUG is not None:
        DEBUG.append(dict(snr=snr, length=length / W, ratio=ratio, balance=float(np.median(bals)),
                          end=end_ratio, depth=float(np.median(depths)), uv=tip))
    reason = "" if conf >= cfg.min_confidence else "weak " + min(ramps, key=ramps.get)
    return TipDetection(conf >= cfg.min_confidence, tip, conf, 0.0, axis=axis, reason=reason), float(np.median(depths))


def _factor(shape: tuple[int, int], width_px: float, cfg: ClassicConfig) -> float:
    return cfg.analysis_scope_px / float(width_px)


def detect_classic(image: np.ndarray, *, width_px: float, config: ClassicConfig,
                   prior_uv: np.ndarray | None = None) -> TipDetection:
    """The tip in a normalised frame (H, W) float32 in [0, 1], scope dark; ``width_px`` the
    scope's expected width in its pixels; ``prior_uv`` (2,) px where the tip is expected."""
    t0 = time.perf_counter()
    img = np.ascontiguousarray(image, dtype=np.float32)
    f = _factor(img.shape, width_px, config)
    small = rescale(img, f)
    f_eff = small.shape[1] / img.shape[1]
    r, rel, c2, s2 = ridge_response(small, config)
    det = _trace(img, r, rel, c2, s2, _seed_band(small, config), f_eff, width_px, config, prior_uv)
    det.time_s = time.perf_counter() - t0
    return det


def tip_from_mask(image: np.ndarray, mask: np.ndarray, *, width_px: float, config: ClassicConfig
                  ) -> TipDetection:
    """The tip from a segmenter's mask (h, w) bool or probabilities, at the frame's or a reduced
    resolution: the mask (``2 min_snr`` where certain) replaces the ridge response."""
    t0 = time.perf_counter()
    img = np.ascontiguousarray(image, dtype=np.float32)
    f = _factor(img.shape, width_px, config)
    small = rescale(img, f)
    m = cv2.resize(np.asarray(mask, dtype=np.float32), (small.shape[1], small.shape[0]),
                   interpolation=cv2.INTER_AREA)
    r = np.clip(m, 0.0, 1.0) * (4.0 * config.min_snr)
    c2, s2 = ridge_response(small, config)[2:]
    det = _trace(img, r, r, c2, s2, _seed_band(small, config), small.shape[1] / img.shape[1], width_px, config, None)
    det.time_s = time.perf_counter() - t0
    return det
