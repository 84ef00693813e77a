"""Labelled C-arm (fluoroscopy) frames of a flexible endoscope, for evaluating tip detectors only.

This renderer is deliberately independent of the phantom's X-ray simulators that training uses
(it shares no code with them), so a detector is scored on frames whose generator it never saw.

Frames: images are ``(H, W)`` float32 in [0, 1], row ``v`` (down), column ``u`` (right), in
pixels; pixel ``(v, u)`` is centred at ``(u, v)`` (integer coordinates). Lengths in mm are
converted with the frame's ``pixel_mm``. Attenuation is a line integral (mu in 1/mm times mm);
the detector sees ``photons * exp(-line integral)``, displayed with the scope DARK.

The scope is a tube of ``SCOPE_DIAMETER_MM`` with a hemispherical end cap; its truth tip is the
centre of that hemisphere (the centreline's last point), so the dark blob ends one radius past
``tip_uv``. Families (:data:`FAMILIES`) differ in frame size, scale, background and distractors.
Frame ``i`` comes from its own seed ``(seed, family, i, attempt)``, so it does not depend on
``n``; a frame whose tip a final check cannot see (darker than its surroundings and than one
width beyond its end) is redrawn with the next attempt.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ctendo_cli.errors import CtendoError
from ctendo_cli.evaluation.xray_backgrounds import (
    SHIFT, DrrSource, VolumesDrrSource, anatomy_background, drr_background, fix, grid,
    log_uniform, poly, rot, soft_step, tip_hard_case)

SCOPE_DIAMETER_MM = 3.0
SUPERSAMPLE = 3                 # scope sub-samples per pixel side (area-averaged transmission)
CENTRELINE_STEP_PX = 0.2        # distance error to the sampled centreline <= step / 2
TIP_MARGIN_PX = 25.0            # the tip stays this far inside every border
VISIBLE_LENGTH_PX = (60.0, 400.0)
MAX_BEND_RAD = np.deg2rad(120.0)
MIN_BEND_RADIUS_MM = 8.0        # a flexible endoscope's tightest bend
P_S_SHAPE = 0.3
P_CORNER_ENTRY = 0.2
MAX_ENTRY_TILT_RAD = np.deg2rad(50.0)
P_NO_SCOPE = 0.10
SCOPE_ATTENUATION = (-np.log(0.90), 7.0)   # centreline line integral: 10 % contrast .. black
MIN_TIP_SNR = 4.0               # the tip's blurred contrast over one pixel's quantum noise
ATTENUATION_BOOST = 1.6
VISIBILITY_BOOSTS = 4
P_HARD_CASE = {"none": 0.6, "dense": 0.2, "wall": 0.2}
KEEP_OUT_WIDTHS = 1.5           # distractors leave the tip's own neighbourhood unchanged
PHOTONS = (500.0, 50000.0)      # counts of the median pixel (automatic exposure control)
BLUR_SIGMA_PX = (0.5, 1.5)
GAMMA = (0.7, 1.4)
P_LOG_DISPLAY = 0.7
P_VIGNETTE = 0.25
WINDOW_PERCENTILES = ((0.0, 0.3), (99.5, 100.0))
# visibility: (brighter - tip) / (brighter + floor) in display units; the floor keeps a few
# grey levels of difference in near-black regions from counting as visible
VISIBLE_CONTRAST = 0.05
VISIBLE_FLOOR = 0.05
MAX_FRAME_ATTEMPTS = 12
CT_FOLDER = "real-ct-abdomen"
DEFAULT_SHARED_DIR = Path(__file__).resolve().parents[3] / "shared" / "data"

FAMILIES: dict[str, str] = {
    "rings": "512x512, 0.3-0.42 mm/px; smooth anatomy, thin dark rings and arcs over the scope",
    "wires": "512x512 / 640x480, 0.3-0.5 mm/px; guide wires, bead lead, plate and screws, "
             "collimator and table edges",
    "ct-drr": "DRR crops of the real abdomen CT at several sizes (487x332 ...), 0.3-0.5 mm/px",
    "scale-0.25": "512x512 at 0.25 mm/px (scope 12 px wide), rings or wires distractors",
    "scale-0.8": "512x512 at 0.8 mm/px (scope 3.75 px wide), rings or wires distractors",
    "no-scope": "every background and distractor above, never a scope",
    "head-drr": "lateral DRRs of head CTs the caller passes (487x332 ...), 0.3-0.5 mm/px, few wires",
}


@dataclass
class FamilyFrame:
    image: np.ndarray        # (H, W) float32 in [0, 1], scope dark
    tip_uv: np.ndarray       # (2,) float64 (u column, v row) px; NaN NaN when no scope
    has_scope: bool
    pixel_mm: float          # mm per pixel
    scope_width_px: float    # SCOPE_DIAMETER_MM / pixel_mm


@dataclass(frozen=True)
class _Spec:
    sizes: tuple[tuple[int, int], ...]     # (H, W)
    pixel_mm: tuple[float, float]
    backgrounds: tuple[str, ...]           # "anatomy" | "drr", drawn uniformly per frame
    distractors: tuple[str, ...]           # keys of _DISTRACTORS, drawn uniformly per frame
    p_no_scope: float = P_NO_SCOPE


_DRR_SIZES = ((332, 487), (512, 512), (480, 640), (384, 384), (400, 600))
_SPECS = {
    "rings": _Spec(((512, 512),), (0.30, 0.42), ("anatomy",), ("rings",)),
    "wires": _Spec(((512, 512), (480, 640)), (0.30, 0.50), ("anatomy",), ("wires",)),
    "ct-drr": _Spec(_DRR_SIZES, (0.30, 0.50), ("drr",), ("none",)),
    "scale-0.25": _Spec(((512, 512),), (0.25, 0.25), ("anatomy",), ("rings", "wires")),
    "scale-0.8": _Spec(((512, 512),), (0.80, 0.80), ("anatomy",), ("rings", "wires")),
    "head-drr": _Spec(_DRR_SIZES, (0.30, 0.50), ("drr",), ("none", "none", "wires")),
    "no-scope": _Spec(_DRR_SIZES, (0.25, 0.80), ("anatomy", "anatomy", "drr"),
                      ("rings", "wires", "none"), p_no_scope=1.0),
}


@dataclass
class _Scope:
    line: np.ndarray         # (N, 2) centreline (u, v) px, entry first, tip last
    width_px: float

    @property
    def tip(self) -> np.ndarray:
        return self.line[-1]

    @property
    def direction(self) -> np.ndarray:
        d = self.line[-1] - self.line[-6]
        return d / np.linalg.norm(d)


@dataclass
class _Imaging:
    photons: float           # open-beam counts per pixel
    blur_sigma: float
    poisson: bool
    log_display: bool
    gamma: float
    window: tuple[float, float]
    gain: np.ndarray         # (H, W) vignetting factor


# ----------------------------------------------------------------------------- scope


def _integrate_curve(start, heading: float, kappa: np.ndarray, step: float) -> np.ndarray:
    """Polyline of len(kappa) + 1 points from ``start``, curvature ``kappa`` (1/px) per step."""
    theta = heading + np.concatenate([[0.0], np.cumsum(kappa[:-1] * step)])
    steps = np.column_stack([np.cos(theta), np.sin(theta)]) * step
    return np.vstack([start, start + np.cumsum(steps, axis=0)])




def _bend_profile(rng, n: int, step: float, kappa_max: float) -> np.ndarray:
    """Smooth curvature along the bend (1/px): one bump or an S, total |turn| <= MAX_BEND_RAD."""
    s = np.linspace(0.0, 1.0, n)

    def bump(centre, width):
        return np.exp(-0.5 * ((s - centre) / width) ** 2)

    if rng.random() < P_S_SHAPE:
        k = bump(rng.uniform(0.2, 0.4), 0.15)
        k -= rng.uniform(0.5, 1.2) * bump(rng.uniform(0.6, 0.8), 0.15)
    else:
        k = bump(rng.uniform(0.3, 0.8), rng.uniform(0.15, 0.5))
    turn = rng.uniform(0.0, MAX_BEND_RAD) * rng.choice([-1.0, 1.0])
    k = k * turn / (np.abs(k).sum() * step + 1e-12)
    return k * min(1.0, kappa_max / (np.abs(k).max() + 1e-12))


def _sample_scope(rng, shape, px: float) -> _Scope:
    """A centreline entering from a border (sometimes near a corner), straight, then bending."""
    h, w = shape
    width, step = SCOPE_DIAMETER_MM / px, CENTRELINE_STEP_PX
    out = width / 2.0 + 2.0                     # start outside, so the border cuts the tube
    inward = (np.pi / 2, -np.pi / 2, 0.0, np.pi)  # top, bottom, left, right
    for _ in range(1000):
        side = int(rng.integers(4))
        corner = rng.random() < P_CORNER_ENTRY
        t = rng.uniform(0.0, 0.12) if corner else rng.uniform(0.12, 0.88)
        t = 1.0 - t if corner and rng.random() < 0.5 else t
        along = t * ((w if side < 2 else h) - 1)
        start = ((along, -out), (along, h - 1 + out), (-out, along), (w - 1 + out, along))[side]
        tilt = rng.uniform(-1.0, 1.0) * MAX_ENTRY_TILT_RAD
        if corner:                              # aim away from the near corner
            tilt = abs(tilt) * (1.0 if (t < 0.5) == (side in (0, 3)) else -1.0)
        n = int((rng.uniform(*VISIBLE_LENGTH_PX) + out) / step)
        n_straight = int(n * rng.uniform(0.15, 0.75))
        kappa = np.zeros(n)
        kappa[n_straight:] = _bend_profile(rng, n - n_straight, step, px / MIN_BEND_RADIUS_MM)
        line = _integrate_curve(np.array(start, float), inward[side] + tilt, kappa, step)
        inside = ((line >= 0) & (line <= [w - 1, h - 1])).all(axis=1)
        first, tip = int(np.argmax(inside)), line[-1]
        visible = (len(line) - first) * step
        if (inside[first:].all() and VISIBLE_LENGTH_PX[0] <= visible <= VISIBLE_LENGTH_PX[1]
                and min(tip[0], tip[1], w - 1 - tip[0], h - 1 - tip[1]) >= TIP_MARGIN_PX):
            return _Scope(line, width)
    raise RuntimeError("no scope centreline fits the frame")  # not reached for these sizes


def _scope_profile(scope: _Scope, shape):
    """Pixels near the scope and the unit thickness sqrt(1 - (d/r)^2) at SUPERSAMPLE^2 points
    of each. Beyond the tip the nearest centreline sample is the tip itself, so the same
    formula makes the hemispherical cap."""
    mask = np.zeros(shape, np.uint8)
    cv2.polylines(mask, [poly(scope.line)], False, 1, int(np.ceil(scope.width_px + 4)),
                  cv2.LINE_8, SHIFT)
    vv, uu = np.nonzero(mask)
    off = (np.arange(SUPERSAMPLE) - (SUPERSAMPLE - 1) / 2.0) / SUPERSAMPLE
    grid = (len(uu), SUPERSAMPLE, SUPERSAMPLE)
    su = np.broadcast_to(uu[:, None, None] + off[None, None, :], grid).ravel()
    sv = np.broadcast_to(vv[:, None, None] + off[None, :, None], grid).ravel()
    r = scope.width_px / 2.0
    d, _ = cKDTree(scope.line).query(np.column_stack([su, sv]), distance_upper_bound=r)
    prof = np.sqrt(np.clip(1.0 - (np.minimum(d, r) / r) ** 2, 0.0, None))
    return (vv, uu), prof.reshape(len(vv), -1)


def _scope_line_integral(profile, shape, attenuation: float) -> np.ndarray:
    """Effective line integral per pixel: -log of the area-averaged transmission."""
    idx, prof = profile
    out = np.zeros(shape, np.float32)
    out[idx] = -np.log(np.mean(np.exp(-attenuation * prof), axis=1))
    return out


def _tip_contrast(L: np.ndarray, scope_L: np.ndarray, tip, sigma: float) -> float:
    """1 - (blurred transmission with the scope / without) at the tip pixel."""
    u, v = np.round(tip).astype(int)
    rad = int(np.ceil(4 * sigma)) + 2          # the blur's support is all that matters there
    win = np.s_[max(v - rad, 0):v + rad + 1, max(u - rad, 0):u + rad + 1]
    at = (v - win[0].start, u - win[1].start)
    with_scope = cv2.GaussianBlur(np.exp(-(L[win] + scope_L[win])), (0, 0), sigma)[at]
    return float(1.0 - with_scope / cv2.GaussianBlur(np.exp(-L[win]), (0, 0), sigma)[at])


def _choose_attenuation(rng, L, profile, scope: _Scope, im: _Imaging) -> float:
    """Centreline line integral: log-uniform, raised until the tip is MIN_TIP_SNR noise sigmas
    darker than its background (faint, but still labelled truthfully)."""
    a = log_uniform(rng, SCOPE_ATTENUATION)
    u, v = np.round(scope.tip).astype(int)
    counts = im.photons * im.gain[v, u] * np.exp(-L[v, u])
    need = min(0.98, MIN_TIP_SNR / np.sqrt(max(counts, 1.0)))
    for _ in range(12):
        scope_L = _scope_line_integral(profile, L.shape, a)
        if _tip_contrast(L, scope_L, scope.tip, im.blur_sigma) >= need:
            break
        a *= ATTENUATION_BOOST
    return a


# ----------------------------------------------------------------------------- distractors
# Each maker: (rng, shape, px, anchor (u, v) it passes through, a_ref the scope's centreline
# line integral, L_bg) -> (additive line-integral layer, whether it may cover the tip evenly).


def _metal(rng, a_ref: float, thick: int) -> float:
    # thin metal must be dense to look as dark as the scope at all
    return a_ref * rng.uniform(1.0, 2.5) * 3.0 / thick


def _ellipse(rng, shape, px, anchor, a_ref, L_bg, arc: bool = False):
    """A thin dark ring (or an arc of one) through ``anchor``: O-rings, cerclage, wire loops."""
    axes, angle, t = rng.uniform(3.0, 25.0, 2) / px, rng.uniform(0, 360), rng.uniform(0, 2 * np.pi)
    centre = anchor - rot(np.deg2rad(angle)) @ (axes * [np.cos(t), np.sin(t)])
    span = rng.uniform(60, 270) if arc else 360.0
    start = np.rad2deg(t) - rng.uniform(0.1, 0.9) * span if arc else 0.0
    thick = int(rng.integers(1, 4))
    layer = np.zeros(shape, np.float32)
    cv2.ellipse(layer, fix(centre), fix(axes), angle, start, start + span, 1.0, thick,
                cv2.LINE_AA, SHIFT)
    return layer * _metal(rng, a_ref, thick), False


def _wire(rng, shape, px, anchor, a_ref, L_bg, beads: bool = False):
    """A straight or gently curved guide wire through ``anchor``; with beads: an ECG lead."""
    n, heading = int(1.5 * max(shape)), rng.uniform(0, 2 * np.pi)
    kappa = np.zeros(n)
    if rng.random() < 0.6:
        wave = 1 + 0.5 * np.sin(np.arange(n) / rng.uniform(40, 200))
        kappa = rng.uniform(-1, 1) * px / rng.uniform(60, 300) * wave   # radius >= 60 mm
    anchor = np.asarray(anchor, float)
    pts = np.vstack([_integrate_curve(anchor, heading + np.pi, -kappa, 1.0)[::-1],
                     _integrate_curve(anchor, heading, kappa, 1.0)[1:]])
    thick = int(rng.integers(1, 4))
    layer = np.zeros(shape, np.float32)
    cv2.polylines(layer, [poly(pts)], False, 1.0, thick, cv2.LINE_AA, SHIFT)
    layer *= _metal(rng, a_ref, thick)
    if beads:
        spacing, radius = int(rng.uniform(8, 25) / px), rng.uniform(1.0, 2.5) / px
        dense = a_ref * rng.uniform(1.5, 3.0) + 1.0
        for p in pts[int(rng.integers(spacing))::spacing]:
            cv2.circle(layer, fix(p), int(radius * (1 << SHIFT)), dense, -1, cv2.LINE_AA, SHIFT)
    return layer, False


def _plate_and_screws(rng, shape, px, anchor, a_ref, L_bg):
    """A bone plate with holes, on an axis through ``anchor``; screws through some holes."""
    axis = rng.uniform(0, 2 * np.pi)
    e, n_ = np.array([np.cos(axis), np.sin(axis)]), np.array([-np.sin(axis), np.cos(axis)])
    length, width = rng.uniform(40, 100) / px, rng.uniform(8, 14) / px
    centre = np.asarray(anchor, float) + e * rng.uniform(-0.4, 0.4) * length
    corners = [centre + (sa * e * length + sb * n_ * width) / 2
               for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    plate, screws = np.zeros(shape, np.float32), np.zeros(shape, np.float32)
    cv2.fillConvexPoly(plate, poly(corners).reshape(-1, 2), 1.0, cv2.LINE_AA, SHIFT)
    for h in np.arange(-length / 2 + 0.7 * width, length / 2 - 0.5 * width,
                       rng.uniform(1.2, 1.8) * width):
        c = centre + e * h
        cv2.circle(plate, fix(c), int(0.3 * width * (1 << SHIFT)), 0.0, -1, cv2.LINE_AA, SHIFT)
        if rng.random() < 0.6:  # a threaded shank (serrated outline) with its head in the hole
            d = rot(rng.uniform(-0.35, 0.35)) @ n_ * rng.choice([-1, 1])
            t = np.arange(0.0, rng.uniform(15, 40) / px, max(2.0, 1.2 / px))
            half = rng.uniform(1.5, 2.5) / px + (np.arange(len(t)) % 2) * 0.4 / px
            side = half[:, None] * np.array([d[1], -d[0]])
            shank = c + np.outer(t, d)
            cv2.fillPoly(screws, [poly(np.vstack([shank + side, (shank - side)[::-1]]))], 1.0,
                         cv2.LINE_AA, SHIFT)
            cv2.circle(screws, fix(c), int(0.35 * width * (1 << SHIFT)), 1.0, -1, cv2.LINE_AA,
                       SHIFT)
    return (plate * max(a_ref, 1.0) * rng.uniform(1.0, 2.0)
            + screws * max(a_ref, 1.5) * rng.uniform(1.5, 3.0)), False


def _collimator(rng, shape, px, anchor, a_ref, L_bg):
    """A straight shutter edge covering up to 15 % of one side: lead (dark) or bare beam."""
    h, w = shape
    side = int(rng.integers(4))
    depth = rng.uniform(0.03, 0.15) * (h if side < 2 else w)
    normal = (-np.pi / 2, np.pi / 2, np.pi, 0.0)[side] + np.deg2rad(rng.uniform(-5, 5))
    point = ((w / 2, depth), (w / 2, h - 1 - depth), (depth, h / 2), (w - 1 - depth, h / 2))[side]
    beyond = soft_step(shape, point, normal, rng.uniform(0.5, 2.0))
    if rng.random() < 0.7:
        return beyond * rng.uniform(3.0, 7.0), False
    return -beyond * L_bg, False                 # no patient there: the bare beam


def _table_edge(rng, shape, px, anchor, a_ref, L_bg):
    """An intensity step (the table's edge); the tip may lie on either side of it."""
    step = soft_step(shape, rng.uniform([0, 0], shape[::-1]), rng.uniform(0, 2 * np.pi),
                      rng.uniform(1.0, 3.0))
    return rng.uniform(0.2, 0.7) * step, True


_DISTRACTORS = {  # maker, min count, max count
    "rings": ((_ellipse, 1, 5), (partial(_ellipse, arc=True), 0, 3)),
    "wires": ((_wire, 1, 3), (partial(_wire, beads=True), 0, 1), (_plate_and_screws, 0, 1),
              (_collimator, 0, 2), (_table_edge, 0, 1)),
    "none": (),
}


def _distractors(rng, kind: str, shape, px: float, L_bg, scope: _Scope | None,
                 a_ref: float) -> np.ndarray:
    """Sum of the kind's distractors, each crossing the shaft (anywhere, without a scope; near
    the tip, sometimes), redrawn when it would change the tip's own neighbourhood."""
    total = np.zeros(shape, np.float32)
    if scope is not None:
        uu, vv = grid(shape)
        w = scope.width_px
        keep = np.hypot(uu - scope.tip[0], vv - scope.tip[1]) <= KEEP_OUT_WIDTHS * w + 2
        from_tip = (len(scope.line) - 1 - np.arange(len(scope.line))) * CENTRELINE_STEP_PX
        inside = ((scope.line >= 0) & (scope.line <= [shape[1] - 1, shape[0] - 1])).all(axis=1)
        shaft = np.nonzero(inside & (from_tip > 2 * w))[0]
        near = np.nonzero(inside & (from_tip > 2 * w) & (from_tip < 4 * w))[0]
    for maker, lo, hi in _DISTRACTORS[kind]:
        for _ in range(int(rng.integers(lo, hi + 1))):
            for _try in range(8):
                if scope is None:
                    anchor = rng.uniform([0, 0], shape[::-1])
                else:
                    pool = near if (rng.random() < 0.3 and len(near)) else shaft
                    anchor = scope.line[pool[int(rng.integers(len(pool)))]]
                layer, may_cover = maker(rng, shape, px, anchor, a_ref, L_bg + total)
                local = layer[keep] if scope is not None else np.zeros(1)
                if np.ptp(local) < 1e-3 and (may_cover or np.abs(local).max() < 1e-3):
                    total += layer
                    break
    return total


# ----------------------------------------------------------------------------- imaging


def _sample_imaging(rng, shape) -> _Imaging:
    gain = np.ones(shape, np.float32)
    if rng.random() < P_VIGNETTE:
        uu, vv = grid(shape)
        c = np.array(shape[::-1]) * rng.uniform(0.4, 0.6, 2)
        rho2 = ((uu - c[0]) ** 2 + (vv - c[1]) ** 2) / (0.25 * (shape[0] ** 2 + shape[1] ** 2))
        gain = np.clip(1.0 - rng.uniform(0.2, 0.5) * rho2, 0.2, 1.0).astype(np.float32)
    return _Imaging(photons=log_uniform(rng, PHOTONS),
                    blur_sigma=float(rng.uniform(*BLUR_SIGMA_PX)),
                    poisson=bool(rng.random() < 0.5),
                    log_display=bool(rng.random() < P_LOG_DISPLAY),
                    gamma=float(rng.uniform(*GAMMA)),
                    window=tuple(float(rng.uniform(*p)) for p in WINDOW_PERCENTILES), gain=gain)


def _expose(rng, L: np.ndarray, im: _Imaging) -> np.ndarray:
    """Blurred (detector PSF) photon counts with quantum noise, windowed and gamma-mapped."""
    transmission = cv2.GaussianBlur(np.exp(-L).astype(np.float32), (0, 0), im.blur_sigma)
    counts = im.photons * im.gain * transmission
    if im.poisson:
        noisy = rng.poisson(counts).astype(np.float32)
    else:  # Gaussian quantum noise plus a little electronic noise
        noise = rng.standard_normal(counts.shape).astype(np.float32)
        noisy = counts + noise * np.sqrt(counts + 4.0)
    y = np.log(np.maximum(noisy, 0.5)) if im.log_display else noisy
    lo, hi = np.percentile(y, im.window)
    return (np.clip((y - lo) / max(hi - lo, 1e-6), 0.0, 1.0) ** im.gamma).astype(np.float32)


def _tip_visible(image: np.ndarray, scope: _Scope) -> bool:
    """Tip darker than the median ~3 widths away, and than one width beyond its end."""
    w, (u, v) = scope.width_px, scope.tip
    uu, vv = grid(image.shape)
    d = np.hypot(uu - u, vv - v)
    at_tip = image[d <= max(1.0, w / 4)].mean()
    around = np.median(image[(d >= 2.5 * w) & (d <= 3.5 * w)])
    ray = scope.tip[:, None] + scope.direction[:, None] * np.linspace(0.1, 1.0, 10) * w
    beyond = ndimage.map_coordinates(image, [ray[1], ray[0]], order=1).mean()
    return all((b - at_tip) / (b + VISIBLE_FLOOR) >= VISIBLE_CONTRAST for b in (around, beyond))


# ----------------------------------------------------------------------------- frames


def _pick(rng, options):
    return options[int(rng.integers(len(options)))]


def _render_frame(rng, spec: _Spec, drr: DrrSource | None) -> FamilyFrame | None:
    shape, px = _pick(rng, spec.sizes), float(rng.uniform(*spec.pixel_mm))
    scope = _sample_scope(rng, shape, px) if rng.random() >= spec.p_no_scope else None
    hard = "none" if scope is None else rng.choice(list(P_HARD_CASE), p=list(P_HARD_CASE.values()))
    if _pick(rng, spec.backgrounds) == "drr" and drr is not None:
        # real anatomy brings its own walls; only "dense" is arranged, by where the crop lies
        L = drr_background(rng, shape, px, drr, scope.tip if hard == "dense" else None)
    else:  # anatomy; also for the mixed no-scope family when the CT is absent
        L = anatomy_background(rng, shape, px)
        if hard != "none":
            L = L + tip_hard_case(rng, shape, scope, hard)
    im = _sample_imaging(rng, shape)
    # automatic exposure control, metered on the patient: PHOTONS is what its median pixel
    # gets, so a thick patient is not all quantum noise
    im.photons /= float(np.median(np.exp(-np.clip(L, 0.0, None))))
    if scope is None:
        a = log_uniform(rng, SCOPE_ATTENUATION)   # only sets how dark the distractors are
    else:
        profile = _scope_profile(scope, shape)
        a = _choose_attenuation(rng, L, profile, scope, im)
    L = np.clip(L + _distractors(rng, _pick(rng, spec.distractors), shape, px, L, scope, a),
                0.0, None)
    if scope is None:
        image = _expose(rng, L, im)
    else:
        # clutter or the display window can still hide a faint tip: keep the scene (its hard
        # background is the point) and darken the scope instead, a few times at most
        for _ in range(VISIBILITY_BOOSTS):
            image = _expose(rng, L + _scope_line_integral(profile, shape, a), im)
            if _tip_visible(image, scope):
                break
            a *= ATTENUATION_BOOST
        else:
            return None
    tip = np.full(2, np.nan) if scope is None else scope.tip.astype(np.float64)
    return FamilyFrame(image=image, tip_uv=tip, has_scope=scope is not None, pixel_mm=px,
                       scope_width_px=SCOPE_DIAMETER_MM / px)


def render_family(name: str, n: int, seed: int, *,
                  shared_dir: Path | None = None, volumes=None) -> list[FamilyFrame]:
    """``n`` frames of family ``name``, deterministic for ``(name, n, seed)``.

    ``shared_dir`` holds ``CT_FOLDER`` (default :data:`DEFAULT_SHARED_DIR`); ``ct-drr`` needs
    it, ``no-scope`` uses anatomy backgrounds in place of DRRs without it. ``head-drr`` takes
    its CT ``volumes`` (objects with ``.hu`` and ``.spacing_mm``, e.g. ``CtVolume``) from the
    caller, who chooses volumes that training never saw.

    Raises
    ------
    CtendoError
        Unknown family (the message lists them); ``ct-drr`` without the CT folder.
    """
    if name not in _SPECS:
        raise CtendoError(f"unknown X-ray family {name!r}; known: {', '.join(FAMILIES)}")
    spec = _SPECS[name]
    folder = Path(shared_dir if shared_dir is not None else DEFAULT_SHARED_DIR) / CT_FOLDER
    if name == "head-drr":
        if not volumes:
            raise CtendoError("the head-drr family needs head CT volumes (volumes=...)")
        drr = VolumesDrrSource(volumes)
    else:
        drr = DrrSource(folder) if "drr" in spec.backgrounds and folder.is_dir() else None
    if name == "ct-drr" and drr is None:
        raise CtendoError("the ct-drr family needs this real CT folder; it is missing", folder)
    family_id = zlib.crc32(name.encode())
    frames = []
    for i in range(n):
        for attempt in range(MAX_FRAME_ATTEMPTS):
            frame = _render_frame(np.random.default_rng([seed, family_id, i, attempt]), spec, drr)
            if frame is not None:
                break
        else:
            raise RuntimeError(f"{name} frame {i}: no attempt gave a visible tip")
        frames.append(frame)
    return frames
