"""The classic tip detector: a ridge filter, minimal paths from the border, the paths' ends.

1. The frame is rescaled so that the scope is ``analysis_scope_px`` wide.
2. A two-scale Hessian ridge filter for dark tubes: the scale-normalised ``sigma^2 (l1 - |l2|)``
   (``l1`` across the tube, ``l2`` along it: a blob or a tube's end gives ``l2 > 0``), as
   ``skimage.filters.sato`` would but with cv2 derivatives (~50x faster), times the balance of
   the contrast against the tube's two sides (an edge or a rim has one side only), divided by
   the filter's response to the frame's own noise: ``r`` is a signal-to-noise ratio.
3. ``skimage.graph.MCP_Geometric`` over ``1 / (floor + min(r / 2 min_snr, 1))`` from the
   strong-ridge pixels near the border (of the frame, or of a saturated area touching it: a
   collimator, the clipped air outside the head). Candidate tips are the ridge's ends (the
   response ahead along the tube, by orientation, falls away); each one's minimal path is cut
   where the ridge is gone for ``end_gap`` widths; an end that another path runs on past, as
   dark, is a point of the scope, not its end.
4. On the full-resolution frame, sections across the shaft give its half-contrast width and
   centre; the profile along the axis gives the half-contrast edge of the end cap. The tip (the
   centre of the hemispherical cap) lies half the measured width inside that edge: both are
   where the tube's chord falls to half its diameter, so blur, gamma and saturation shift them
   alike.
5. The confidence is the smallest of ramps over the path's SNR, length, width, side balance and
   what lies past the end (nothing as dark as the shaft in a fan about the axis); each ramp is
   0.5 at its threshold. The most confident candidate wins, the darker shaft on a tie.

Every length is in units of the scope's width (``width_px``, full-resolution pixels).
"""

from __future__ import annotations

import time
from functools import lru_cache

import cv2
import numpy as np
from skimage.graph import MCP_Geometric

from ctendo_cli.vision.config import ClassicConfig
from ctendo_cli.vision.preprocess import rescale, to_full_px
from ctendo_cli.vision.types import TipDetection

DEBUG: list | None = None  # a list: each refined candidate's features are appended (development)


def _ramp(x: float, threshold: float, width: float) -> float:
    """0 at ``threshold - width``, 0.5 at ``threshold``, 1 at ``threshold + width``."""
    return float(np.clip(0.5 + 0.5 * (x - threshold) / width, 0.0, 1.0))


def _med(a: np.ndarray) -> float:
    return float(np.partition(a, len(a) // 2)[len(a) // 2])


def _hessian_line(small: np.ndarray, sg: float):
    """Smoothed frame, scale-normalised line response ``sg^2 (l1 - |l2|)``, ``dxx - dyy``,
    ``dxy`` and ``l1 - l2``."""
    g = cv2.GaussianBlur(small, (0, 0), sg, borderType=cv2.BORDER_REFLECT)
    dxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3, scale=0.25, borderType=cv2.BORDER_REFLECT)
    dyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3, scale=0.25, borderType=cv2.BORDER_REFLECT)
    dxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3, scale=0.25, borderType=cv2.BORDER_REFLECT)
    dd = dxx - dyy
    d = cv2.magnitude(dd, 2.0 * dxy) + np.float32(1e-12)
    tr = dxx + dyy
    line = (0.5 * sg * sg) * (tr + d - np.abs(tr - d))
    return g, line, dd, dxy, d


@lru_cache(maxsize=64)
def _noise_gain(sg: float) -> float:
    """Robust std of the line response to unit white noise at scale ``sg`` (computed once)."""
    noise = np.random.default_rng(0).standard_normal((128, 128)).astype(np.float32)
    line = _hessian_line(noise, sg)[1][16:-16, 16:-16]
    return float(1.4826 * np.median(np.abs(line - np.median(line))))


def pixel_noise(small: np.ndarray, cfg: ClassicConfig) -> float:
    """The frame's noise std: Immerkaer's Laplacian-difference kernel, a median over pixels
    that are not clipped (texture and flat saturated areas hardly count)."""
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32) / 6.0
    e = np.abs(cv2.filter2D(small, -1, k, borderType=cv2.BORDER_REFLECT))[::2, ::2]
    s = small[::2, ::2]
    ok = (s > cfg.saturated_level) & (s < 1.0 - cfg.saturated_level)
    vals = e[ok] if ok.sum() > 0.05 * ok.size else e.ravel()
    return 1.4826 * _med(vals) + 1e-5


@lru_cache(maxsize=8)
def _grid(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    xx, yy = np.meshgrid(np.arange(shape[1], dtype=np.float32), np.arange(shape[0], dtype=np.float32))
    xx.flags.writeable = yy.flags.writeable = False
    return xx, yy


def ridge_response(small: np.ndarray, cfg: ClassicConfig) -> tuple[np.ndarray, ...]:
    """Dark-tube response of the analysis-scale frame: ``(snr, depth, cos 2t, sin 2t)``: the
    response in units of its noise, the contrast below the darker side (intensity), and the
    doubled angle ``t`` of the across-tube direction, at the strongest scale."""
    xx, yy = _grid(small.shape)
    snr, depth = np.zeros_like(small), np.zeros_like(small)
    c2o, s2o = np.ones_like(small), np.zeros_like(small)
    sigma_n = pixel_noise(small, cfg)
    off = np.float32(cfg.side_offset * cfg.analysis_scope_px)
    for s in cfg.ridge_sigmas:
        sg = float(s * cfg.analysis_scope_px)
        g, line, dd, dxy, d = _hessian_line(small, sg)
        c2 = np.divide(dd, d, out=dd)
        s2 = np.divide(dxy, d, out=d)  # sin 2t / 2
        nx = np.sqrt(cv2.max(c2 * 0.5 + 0.5, 0.0)) * off
        ny = np.copysign(np.sqrt(cv2.max(0.5 - c2 * 0.5, 0.0)), s2) * off
        a = cv2.remap(g, xx + nx, yy + ny, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        b = cv2.remap(g, cv2.subtract(xx, nx), cv2.subtract(yy, ny), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REFLECT)
        lo, hi = cv2.min(a, b) - g, cv2.max(a, b) - g
        # line * balance / noise, the balance min/max of the two sides' contrast in [0, 1]
        q = cv2.max(line, 0.0) * np.clip(lo / cv2.max(hi, 1e-6), 0.0, 1.0)
        q *= np.float32(1.0 / (sigma_n * _noise_gain(round(sg, 3))))
        better = q > snr
        np.copyto(snr, q, where=better)
        np.copyto(c2o, c2, where=better)
        np.copyto(s2o, s2 * 2.0, where=better)
        cv2.max(depth, lo, dst=depth)
    return snr, depth, c2o, s2o


def _seed_band(small: np.ndarray, cfg: ClassicConfig) -> np.ndarray:
    """Where the scope enters (analysis scale): near the frame's border, or near the edge of a
    saturated area touching it (a collimator's dark band; the bright air outside the head,
    where the display clips the shaft away)."""
    w = cfg.analysis_scope_px
    lvl = cfg.saturated_level
    sat = ((small <= lvl) | (small >= 1.0 - lvl)).astype(np.uint8)
    valid = np.ones_like(sat)
    if sat.any():
        k = max(3, int(round(cfg.collimator_width * w)) | 1)
        sat = cv2.morphologyEx(sat, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        _, lab = cv2.connectedComponents(sat, connectivity=4)
        edge = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
        if edge.max() > 0:
            valid[np.isin(lab, edge[edge > 0])] = 0
    band = max(1, int(round(cfg.seed_band * w)))
    inner = cv2.erode(valid, np.ones((2 * band + 1, 2 * band + 1), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (valid > 0) & (inner == 0)


def _endness(r3: np.ndarray, c2: np.ndarray, s2: np.ndarray, ij: np.ndarray, reach: float) -> np.ndarray:
    """At pixels ``ij`` (n, 2), how much the ridge ends: ``(min(here, behind) - ahead) / here``
    along the tube, either way round; the response ahead and behind counts by its alignment."""
    y, x = ij[:, 0].astype(np.float32), ij[:, 1].astype(np.float32)
    c, s, r = c2[ij[:, 0], ij[:, 1]], s2[ij[:, 0], ij[:, 1]], r3[ij[:, 0], ij[:, 1]]
    ex = -reach * np.copysign(np.sqrt(np.maximum(0.5 - 0.5 * c, 0.0)), s)  # along = (-n_y, n_x)
    ey = reach * np.sqrt(np.maximum(0.5 + 0.5 * c, 0.0))
    side = []
    for sgn in (1.0, -1.0):
        mx, my = (x + sgn * ex)[None], (y + sgn * ey)[None]
        rf, cf, sf = (cv2.remap(m, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
                      for m in (r3, c2, s2))
        side.append(rf * np.sqrt(np.clip(0.5 + 0.5 * (c * cf + s * sf), 0.0, 1.0)))
    fwd, bwd = side
    return np.maximum(np.minimum(r, bwd) - fwd, np.minimum(r, fwd) - bwd) / np.maximum(r, 1e-6)


def _trace(image: np.ndarray, r: np.ndarray, snr: np.ndarray, depth: np.ndarray, c2: np.ndarray,
           s2: np.ndarray, band: np.ndarray, factor: float, width_px: float, cfg: ClassicConfig,
           prior_uv: np.ndarray | None) -> TipDetection:
    """Minimal paths over ``r`` (analysis scale) from ``band`` to the ridge's ends; the best
    end, refined on ``image`` and judged with ``snr`` along its path."""
    w = cfg.analysis_scope_px
    strong = r >= cfg.min_snr
    seeds = np.argwhere(band & strong)
    if len(seeds) == 0:
        return TipDetection.none("no ridge reaches the border")
    # The paths run on the strong ridge and across gaps up to ``gap_bridge``, in the pieces of
    # it that touch a seed: the minimal paths over that box only.
    gap = 2 * max(1, int(round(cfg.gap_bridge * w))) + 1
    support = cv2.dilate(strong.view(np.uint8), np.ones((gap, gap), np.uint8))
    n_lab, lab = cv2.connectedComponents(support, connectivity=8)
    lut = np.zeros(n_lab, bool)
    lut[lab[seeds[:, 0], seeds[:, 1]]] = True
    lut[0] = False
    support = lut[lab]
    ys, xs = np.nonzero(support.any(axis=1))[0], np.nonzero(support.any(axis=0))[0]
    box = (slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1))
    org = np.array([ys[0], xs[0]])
    sub = support[box]
    cost = np.full(sub.shape, np.inf)
    cost[sub] = 1.0 / (cfg.path_cost_floor + np.minimum(r[box][sub] * (0.5 / cfg.min_snr), 1.0))
    mcp = MCP_Geometric(cost, fully_connected=True)
    cum = np.full(r.shape, np.inf)
    cum[box] = mcp.find_costs(seeds - org)[0]
    # The path wanders across the ridge's width: read the maps as their 3 x 3 maxima.
    k3 = np.ones((3, 3), np.uint8)
    r3, d3, q3 = cv2.dilate(r, k3), cv2.dilate(depth, k3), cv2.dilate(snr, k3)
    ij = np.argwhere((r >= 2.0 * cfg.min_snr) & np.isfinite(cum))
    if len(ij) == 0:
        return TipDetection.none("no strong ridge reached from the border")
    e = _endness(r3, c2, s2, ij, cfg.end_reach * w)
    score = np.zeros(r.shape, np.float32)
    keep = e >= cfg.min_endness
    score[ij[keep, 0], ij[keep, 1]] = e[keep] * np.log1p(r[ij[keep, 0], ij[keep, 1]])
    k = max(3, int(round(cfg.leaf_window * w)) | 1)
    cands = np.argwhere((score > 0) & (score >= cv2.dilate(score, np.ones((k, k), np.uint8))))
    if len(cands) == 0:
        return TipDetection.none("no ridge end reached from the border")
    cands = cands[np.argsort(-score[cands[:, 0], cands[:, 1]])[: cfg.candidates]]
    paths = []
    for cand in cands:
        full = np.asarray(mcp.traceback(tuple(cand - org))) + org
        last = _cut(r3[full[:, 0], full[:, 1]], cfg)
        if last >= 1:
            full = full[: last + 1]
            paths.append((full.astype(float), d3[full[:, 0], full[:, 1]], q3[full[:, 0], full[:, 1]]))
    best, best_key = TipDetection.none("no path with a ridge end"), -np.inf
    for i, (path, _, qp) in enumerate(paths):
        end = path[-1]
        if any(np.hypot(*(end - other[0][-1])) < w for other in paths[:i]):
            continue
        if any(_runs_past(end, other[0], other[1], cfg) for j, other in enumerate(paths) if j != i):
            continue
        det, shaft_depth = _refine(image, path, _med(qp), factor, width_px, cfg)
        key = det.confidence + cfg.depth_weight * shaft_depth
        if prior_uv is not None and np.all(np.isfinite(det.uv)):
            d = np.hypot(*(det.uv - np.asarray(prior_uv, float))) / (cfg.prior_sigma * width_px)
            key *= 0.5 + 0.5 * np.exp(-0.5 * d * d)
        if key > best_key:
            best, best_key = det, key
    return best


def _runs_past(end: np.ndarray, path: np.ndarray, dp: np.ndarray, cfg: ClassicConfig) -> bool:
    """Whether ``path`` passes within a width of ``end`` and goes on past it for two widths,
    with a depth ``dp`` at least ``ridge_end_fraction`` of that over the two widths before."""
    w = cfg.analysis_scope_px
    d = np.hypot(*(path - end).T)
    i = int(np.argmin(d))
    n = int(round(2.0 * w))
    if d[i] > w or len(path) - i <= n:
        return False
    return _med(dp[i + 1:i + 1 + n]) >= cfg.ridge_end_fraction * _med(dp[max(0, i - n):i + 1])


def _cut(rp: np.ndarray, cfg: ClassicConfig) -> int:
    """Index of the path's last point before its response stays below ``min_snr`` for
    ``end_gap`` widths (the ridge is gone: the scope ended); -1 if none."""
    n = len(rp)
    g = max(1, int(round(cfg.end_gap * cfg.analysis_scope_px)))
    below = rp < cfg.min_snr
    run = np.convolve(below.astype(int), np.ones(g, int), mode="full")[g - 1:]  # below[i:i+g]
    stop = np.flatnonzero((run >= np.minimum(g, n - np.arange(n))) & below)
    return int(stop[0] - 1) if len(stop) else n - 1


def _sample(image: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` at ``pts`` (..., 2) (u, v)."""
    m = pts.reshape(1, -1, 2).astype(np.float32)
    return cv2.remap(image, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(pts.shape[:-1])


def _profile(image: np.ndarray, p: np.ndarray, along: np.ndarray, across: np.ndarray,
             t: np.ndarray, spread: float) -> np.ndarray:
    """Mean intensity at ``p + t along`` over three lines ``-spread, 0, spread`` ``across``."""
    off = np.array([-spread, 0.0, spread])
    pts = p + t[None, :, None] * along + off[:, None, None] * across
    return _sample(image, pts).mean(axis=0)


def _half_crossing(prof: np.ndarray, t: np.ndarray, i0: int, level: float) -> float:
    """First ``t`` past index ``i0`` where ``prof`` rises above ``level`` (linear interpolation)."""
    above = np.flatnonzero(prof[i0:] >= level)
    if len(above) == 0:
        return float(t[-1])
    j = i0 + int(above[0])
    if j == 0:
        return float(t[0])
    a, b = prof[j - 1], prof[j]
    return float(t[j - 1] + (t[j] - t[j - 1]) * np.clip((level - a) / max(b - a, 1e-9), 0.0, 1.0))


def _cross_section(image: np.ndarray, p: np.ndarray, along: np.ndarray, W: float,
                   cfg: ClassicConfig) -> tuple[np.ndarray, float, float, float]:
    """Profile across the tube at ``p``: ``(centre, half-contrast width, side balance, depth)``."""
    t = np.arange(-cfg.profile_reach, cfg.profile_reach + 1e-9, 0.1) * W
    across = np.array([-along[1], along[0]])
    prof = _profile(image, p, across, along, t, 0.1 * W)
    mid = np.abs(t) <= 0.5 * W
    i0 = int(np.flatnonzero(mid)[np.argmin(prof[mid])])
    c = prof[i0]
    sides = [_med(prof[t <= -cfg.side_offset * W]), _med(prof[t >= cfg.side_offset * W])]
    lo, hi = sorted(b - c for b in sides)
    plus = _half_crossing(prof, t, i0, 0.5 * (c + sides[1]))
    minus = -_half_crossing(prof[::-1], -t[::-1], len(t) - 1 - i0, 0.5 * (c + sides[0]))
    return p + 0.5 * (plus + minus) * across, plus - minus, lo / max(hi, 1e-6), 0.5 * (lo + hi)


def _refine(image: np.ndarray, path: np.ndarray, snr: float, factor: float, width_px: float,
            cfg: ClassicConfig) -> tuple[TipDetection, float]:
    """The tip on the full-resolution frame from a cut path ((n, 2) rows, cols at analysis
    scale, border -> end), and the shaft's depth (its contrast below its sides)."""
    W = width_px
    uv = to_full_px(path[:, ::-1], factor)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(uv, axis=0).T))])
    length = s[-1]
    at = lambda x: np.array([np.interp(x, s, uv[:, 0]), np.interp(x, s, uv[:, 1])])
    secs = []
    for back in cfg.stations:
        sb = length - back * W
        if sb >= 0:
            d = at(sb + 0.5 * W) - at(sb - 0.5 * W)
            secs.append(_cross_section(image, at(sb), d / max(np.hypot(*d), 1e-9), W, cfg))
    if len(secs) < 2:
        return TipDetection.none("path too short"), 0.0
    centres = np.array([c[0] for c in secs])
    fwhm, bal, depth = (float(np.median([c[k] for c in secs])) for k in (1, 2, 3))
    axis = centres[0] - centres[-1]
    axis /= max(np.hypot(*axis), 1e-9)
    across = np.array([-axis[1], axis[0]])
    # Along the axis from the nearest section: the shaft's level, then the half-contrast edge.
    p0 = centres[0]
    ta = np.arange(-0.5, cfg.stations[0] + cfg.profile_reach + 1e-9, 0.1) * W
    prof = _profile(image, p0, axis, across, ta, 0.1 * W)
    shaft = _med(prof[np.abs(ta) <= 0.3 * W])
    t_end = float(np.hypot(*(uv[-1] - p0)))
    sel = (ta >= t_end + 0.5 * W) & (ta <= t_end + 1.5 * W)
    bg = _med(prof[sel]) if sel.any() else float(prof[-1])
    i0 = int(np.searchsorted(ta, 0.0))
    for _ in range(2):
        cross = _half_crossing(prof, ta, i0, 0.5 * (shaft + bg))
        sel = (ta >= cross + cfg.bg_start * W) & (ta <= cross + (cfg.bg_start + 1.0) * W)
        if sel.any():
            bg = _med(prof[sel])
    # The cap's centre: half the tube's half-contrast width inside the cap's half-contrast
    # edge, re-centred across by a section just behind it.
    tip = p0 + (cross - cfg.cap_offset * 0.5 * fwhm) * axis
    tip = _cross_section(image, tip - 0.25 * W * axis, axis, W, cfg)[0] + 0.25 * W * axis
    # Past the end, in a fan about the axis (a bend turns the scope off a straight line),
    # nothing as dark as the shaft: the darkest direction's level.
    phi = np.deg2rad(np.linspace(-cfg.fan_deg, cfg.fan_deg, 2 * int(cfg.fan_deg // 10) + 1))
    rho = np.array([0.9, 1.1, 1.3])[:, None] * W
    fan = tip + (rho * np.cos(phi))[..., None] * axis + (rho * np.sin(phi))[..., None] * across
    ahead = float(_sample(image, fan).mean(axis=0).min())
    ratio = fwhm / (0.866 * W)  # a tube's chord is half its diameter 0.866 radii off its axis
    end_ratio = (min(bg, ahead) - shaft) / max(depth, 1e-6)
    lo_w, hi_w = cfg.width_ratio
    ramps = {
        "snr": _ramp(snr, cfg.accept_snr, 0.5 * cfg.accept_snr),
        "length": _ramp(length / W, cfg.min_path_widths, 0.5 * cfg.min_path_widths),
        "width": min(_ramp(ratio, lo_w, 0.2 * lo_w), _ramp(-ratio, -hi_w, 0.2 * hi_w)),
        "balance": _ramp(bal, cfg.min_balance, 0.5 * cfg.min_balance),
        "end": _ramp(end_ratio, cfg.min_end_ratio, 0.5 * cfg.min_end_ratio),
    }
    conf = min(ramps.values())
    if DEBUG is not None:
        DEBUG.append(dict(snr=snr, length=length / W, ratio=ratio, balance=bal, end=end_ratio,
                          depth=depth, uv=tip, path=uv, conf=conf))
    reason = "" if conf >= cfg.min_confidence else "weak " + min(ramps, key=ramps.get)
    return TipDetection(conf >= cfg.min_confidence, tip, conf, 0.0, axis=axis, reason=reason), depth


def _analysis(image: np.ndarray, width_px: float, cfg: ClassicConfig):
    img = np.ascontiguousarray(image, dtype=np.float32)
    small = rescale(img, cfg.analysis_scope_px / float(width_px))
    return img, small, small.shape[1] / img.shape[1]


def detect_classic(image: np.ndarray, *, width_px: float, config: ClassicConfig,
                   prior_uv: np.ndarray | None = None) -> TipDetection:
    """The tip in a normalised frame (H, W) float32 in [0, 1], scope dark; ``width_px`` the
    scope's expected width in its pixels; ``prior_uv`` (2,) px where the tip is expected (among
    candidates, those near it are preferred)."""
    t0 = time.perf_counter()
    img, small, f = _analysis(image, width_px, config)
    r, depth, c2, s2 = ridge_response(small, config)
    det = _trace(img, r, r, depth, c2, s2, _seed_band(small, config), f, width_px, config, prior_uv)
    det.time_s = time.perf_counter() - t0
    return det


def tip_from_mask(image: np.ndarray, mask: np.ndarray, *, width_px: float, config: ClassicConfig
                  ) -> TipDetection:
    """The tip from a segmenter's mask (h, w), bool or probabilities, at the frame's or a
    reduced resolution: the mask (``4 min_snr`` where certain) replaces the ridge response as
    the paths' cost and the ridge's ends; the end steps are those of :func:`detect_classic`."""
    t0 = time.perf_counter()
    img, small, f = _analysis(image, width_px, config)
    m = cv2.resize(np.asarray(mask, dtype=np.float32), (small.shape[1], small.shape[0]),
                   interpolation=cv2.INTER_AREA)
    snr, depth, c2, s2 = ridge_response(small, config)
    r = np.clip(m, 0.0, 1.0) * np.float32(4.0 * config.min_snr)
    det = _trace(img, r, snr, depth, c2, s2, _seed_band(small, config), f, width_px, config, None)
    det.time_s = time.perf_counter() - t0
    return det
