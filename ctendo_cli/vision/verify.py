"""The whole-path tests of an accepted tip (:func:`verify_scope_path`): a uniform tube of the
scope's width, dark on both sides of every cross-section (:func:`path_sections`), straight
from the border but for its distal bending part (:func:`_straight_start`,
:func:`_shaft_deviation`, :func:`_backtrack`).
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.vision.config import DetectConfig
from ctendo_cli.vision.numeric import (
    _bilinear, _median, _norm2, _percentile, _resample_polyline, _row_norms, _segment_lengths,
    _tangents, _unit, tube_fwhm_px)


def path_sections(sm: np.ndarray, path: np.ndarray, r_px: float, *, step: float = 3.0,
                  skip_tip_px: float = 0.0) -> dict[str, np.ndarray]:
    """Tube cross-sections along a whole path (M, 2) (u, v), entry -> tip, full-res px.

    ``sm``: :func:`smooth_frame` of the frame. Sections every ``step`` px of arc length (those
    within ``skip_tip_px`` of the tip's end and those whose profile leaves the image are
    dropped), each a profile across the path's local normal. Returns arrays (K,): ``t`` (arc
    length from the entry, px), ``dip`` (the darkest sample within one radius + 2 px of the
    path), ``left`` / ``right`` (mean grey level beyond 1.6 radii on either side) and ``width``
    (px below half way from the dip to the darker side, around the dip: the FWHM for a tube).
    """
    import cv2

    pts = _resample_polyline(path, step)
    cum = np.arange(len(pts)) * step
    keep = cum <= cum[-1] - skip_tip_px
    k = max(int(round(2 * r_px / step)), 1)
    tang = _tangents(pts)
    tang = cv2.blur(tang[:, None, :].astype(np.float32), (1, 2 * k + 1))[:, 0, :].astype(float)
    tang /= np.maximum(_row_norms(tang), 1e-9)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    half = 2.2 * r_px + 3.0
    ds = SECTION_SAMPLE_PX
    s_lat = np.arange(-half, half + 0.01, ds)
    h, w = sm.shape
    reach = pts[:, None, :] + half * np.stack([nrm, -nrm], axis=1)
    inside = np.all((reach >= 0) & (reach <= [w - 1, h - 1]), axis=(1, 2))
    keep &= inside
    pts, nrm, cum = pts[keep], nrm[keep], cum[keep]
    uu = pts[:, 0:1] + s_lat[None] * nrm[:, 0:1]
    vv = pts[:, 1:2] + s_lat[None] * nrm[:, 1:2]
    prof = _bilinear(sm, uu, vv)  # (K, S)
    core = np.abs(s_lat) <= r_px + 2.0
    dip = prof[:, core].min(axis=1)
    left = prof[:, s_lat < -1.6 * r_px].mean(axis=1)
    right = prof[:, s_lat > 1.6 * r_px].mean(axis=1)
    level = dip + 0.5 * (np.minimum(left, right) - dip)
    width = ds * ((prof <= level[:, None]) & (np.abs(s_lat) <= 2.0 * r_px)[None]).sum(axis=1)
    return {"t": cum, "dip": dip, "left": left, "right": right, "width": width}


#: Spacing (px) of the samples across the path in :func:`path_sections`: the width is counted in
#: these steps, fine enough against the 0.9-tube-width test of :func:`verify_scope_path`.
SECTION_SAMPLE_PX = 0.5


def verify_scope_path(sm: np.ndarray, path: np.ndarray, config: DetectConfig, *,
                      end_balance: bool = True, straight_shaft: bool = True) -> str:
    """The whole-path test of an accepted tip: "" if the path (M, 2) (u, v), entry -> tip, full-res
    px, looks like the scope along its length, else the reason.

    A real scope is a uniform tube of known width from the border to the tip, straight but for
    its distal ``bending_length_mm`` (:func:`_shaft_deviation`), darker than the background on
    *both* sides of every cross-section (:func:`path_sections`, on ``sm``, the frame's
    :func:`smooth_frame`). What passes the tip's local checks and fails here: a path that runs
    from the scope onto a contour (it bends too early), the dark rim of a bright structure (an
    edge: one side far brighter than the other, so the median of min(side contrast) /
    max(side contrast) is low, over the whole path or its last :data:`END_STRETCH_PX`), a thin
    wire (the widest tenth of its cross-sections is still narrower than the tube; or its
    median, where it runs onto a wider rim) and a band wider than blur can make the tube
    (:data:`MEDIAN_WIDTH_RATIO`). ``end_balance=False`` leaves out the test of the last
    stretch, for a tip that other evidence confirms (a scope ending beside a dark wall is
    one-sided there too); ``straight_shaft=False`` the straight-shaft test, for the ``classic``
    method (other renderers draw shafts curved all along; the hairpin test stays).
    """
    dev = _shaft_deviation(path, config) if straight_shaft else 0.0
    if dev > config.shaft_tol_px:
        return (f"the path bends {dev:.1f} px off a straight shaft more than "
                f"{config.bending_length_mm:g} mm before its end, not the scope")
    back_px = _backtrack(path, config)
    if back_px > config.max_backtrack_mm / config.pixel_mm:
        return (f"the path runs {back_px * config.pixel_mm:.1f} mm back toward its entry (more "
                f"than max_backtrack_mm, {config.max_backtrack_mm:g} mm), not the scope")
    r_px = config.scope_radius_mm / config.pixel_mm
    sec = path_sections(sm, path, r_px, step=5.0, skip_tip_px=2.0 * r_px)
    if len(sec["t"]) < MIN_SECTIONS:
        return ""  # too short a path to judge (a small region of interest): the tip checks decide
    d_l, d_r = sec["left"] - sec["dip"], sec["right"] - sec["dip"]
    ratio = np.minimum(d_l, d_r) / np.maximum(np.maximum(d_l, d_r), 1e-6)  # per section
    balance = _median(ratio)
    if balance < config.min_side_balance:
        return f"one-sided dark line along the path (side balance {balance:.2f}), not a tube"
    # The end of a path that leaves the scope onto a rim: the whole-path median is the shaft's.
    bal_end = _median(ratio[sec["t"] >= sec["t"][-1] - END_STRETCH_PX])
    if end_balance and bal_end < END_BALANCE_FRACTION * config.min_side_balance:
        return f"one-sided dark line at the path's end (side balance {bal_end:.2f}), not a tube"
    w90 = _percentile(sec["width"], 90.0) / tube_fwhm_px(r_px)
    if w90 < config.min_path_width_ratio:
        return f"thinner than the scope along its path (width ratio {w90:.2f})"
    # A wire that runs onto a wider rim: the rim's sections make the widest tenth, its own the
    # median.
    w50 = _median(sec["width"]) / tube_fwhm_px(r_px)
    if w50 < MEDIAN_WIDTH_RATIO[0]:
        return f"thinner than the scope along most of its path (median width ratio {w50:.2f})"
    if w50 > MEDIAN_WIDTH_RATIO[1]:
        return f"wider than the scope along most of its path (median width ratio {w50:.2f})"
    return ""


#: Bounds of the median cross-section width along a path, over the unblurred tube's FWHM
#: (:func:`verify_scope_path`; widths count in 0.5 px steps). The scope's is 0.73-1.29 on the
#: development sets; blur cannot widen it past ~1.3 (the detector's sigma <= 1.4 px and
#: smooth_frame's 1.5 px on a 7 px tube), and a dark bone slab at the border reads 1.9.
MEDIAN_WIDTH_RATIO = (0.69, 1.45)

#: Fewest cross-sections along a path for :func:`verify_scope_path` to judge it.
MIN_SECTIONS = 8

#: :func:`verify_scope_path` also tests the last ``END_STRETCH_PX`` of a path (before the tip's
#: end cap), with the side balance relaxed to this fraction (a scope may end beside a wall:
#: 0.4 rejected four such tips on the development sets, and since the path tests reject a
#: hairpin (:func:`_backtrack`), 0.15 to 0 change no other frame there).
END_STRETCH_PX, END_BALANCE_FRACTION = 40.0, 0.15


def _chord_deviation(pts: np.ndarray, skip: int = 0) -> float:
    """Largest distance (px) of the points (M, 2) from the chord through the first and last,
    leaving out the ``skip`` farthest."""
    a, d = pts[0], pts[-1] - pts[0]
    L = _norm2(d)
    if L < 1e-6:
        return np.inf
    dev = np.abs((pts[:, 0] - a[0]) * d[1] - (pts[:, 1] - a[1]) * d[0])
    if skip <= 0:
        return float(np.max(dev)) / L
    if len(dev) <= skip:
        return 0.0
    k = len(dev) - 1 - skip
    return float(np.partition(dev, k)[k]) / L


def _straight_start(branch: np.ndarray, config: DetectConfig, scale: float = 1.0) -> bool:
    """The shape prior's rigid shaft: the first ``straight_shaft_px`` of the branch from the
    border deviate at most ``straight_tol_px`` from their chord (a skull contour does not);
    the tolerance grows with the mask's pixel (``scale`` full-res px), whose skeleton is jagged.
    The first ``2 scale`` px are left out: a skeleton hooks where its mask meets the border; so
    are the :data:`STRAIGHT_SKIP` points farthest from the chord (a crossing's jog)."""
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(branch))])
    n = int(np.searchsorted(cum, min(config.straight_shaft_px, 0.6 * cum[-1])))
    i0 = min(int(np.searchsorted(cum, 2.0 * scale)), max(n - 2, 0))
    if n - i0 < 2:
        return True
    tol = max(config.straight_tol_px, 1.6 * scale)
    return _chord_deviation(branch[i0:n + 1], STRAIGHT_SKIP) <= tol


#: :func:`_straight_start` leaves out this many skeleton points farthest from the chord: where a
#: wire crosses the shaft, the skeleton's junction jogs the path a few px for a point or two
#: (three development frames had no candidate left; none changed otherwise).
STRAIGHT_SKIP = 2

#: The bending part's length in the image, over ``bending_length_mm / pixel_mm``: magnification
#: (the scope up to ~50 mm nearer the source than gamma_p: 1.09) times the jagged skeleton's
#: arc-length excess (up to ~8 %), rounded up.
BEND_MARGIN = 1.35

#: Shortest stretch of shaft (px) :func:`_shaft_deviation` judges.
MIN_SHAFT_PX = 20.0


def _bending_start(path: np.ndarray, config: DetectConfig) -> tuple[int, int]:
    """Indices (i0, i1) of the path's (M, 2) rigid shaft, ``path[i0:i1]``: from past the
    skeleton's hook at the border to where the distal ``bending_length_mm`` (with
    :data:`BEND_MARGIN`) begins; ``i1 <= i0 + 1`` where the path is shorter than that."""
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(path))])
    i0 = int(np.searchsorted(cum, 4.0))  # the skeleton's hook at the border (_straight_start)
    i1 = int(np.searchsorted(cum, cum[-1] - BEND_MARGIN * config.bending_length_mm
                             / config.pixel_mm, side="right"))
    if i1 <= i0 + 1 or cum[i1 - 1] - cum[i0] < MIN_SHAFT_PX:
        return i0, i0
    return i0, i1


def _shaft_deviation(path: np.ndarray, config: DetectConfig) -> float:
    """How far (px) the path (M, 2), entry -> end, strays from a straight line before its
    bending part: 0 if that stretch is too short to judge.

    Only the distal ``bending_length_mm`` of the scope (flexible section and wrist) bends; the
    rest is the rigid shaft, whose projection is a straight line. A path that runs from the
    shaft onto a contour and along it (a sinus rim, a skull edge) bends far from its end.
    """
    i0, i1 = _bending_start(path, config)
    return _chord_deviation(path[i0:i1]) if i1 > i0 + 1 else 0.0


def _backtrack(path: np.ndarray, config: DetectConfig) -> float:
    """How far (px) the path (M, 2), entry -> end, runs back toward its entry along the shaft's
    direction (the largest drop of the projection onto it below its running maximum).

    The shaft's direction is its chord (:func:`_bending_start`), or the path's first
    :data:`MIN_SHAFT_PX` where the path is too short to have one. The scope's bending part
    turns at most ~90-130 deg and its last segment, the wrist, is short, so its projection runs
    back a few mm at most; a path that leaves the scope onto a rim and follows the rim back
    alongside the shaft (a hairpin) runs back far.
    """
    i0, i1 = _bending_start(path, config)
    if i1 <= i0 + 1:
        cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(path))])
        i0, i1 = 0, min(int(np.searchsorted(cum, MIN_SHAFT_PX)) + 1, len(path))
    d = path[i1 - 1] - path[i0]
    if _norm2(d) < 1e-6:
        return 0.0
    s = (path - path[i0]) @ _unit(d)
    return float(np.max(np.maximum.accumulate(s) - s))
