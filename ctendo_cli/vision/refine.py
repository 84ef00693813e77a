"""Step 3, the endpoint: the paper's skeleton end refined to sub-pixel on the full-resolution
image (:func:`refine_tip`).

The scope's axis is fitted (a quadratic) through the centres of cross-profiles behind the tip
(:func:`_cross_sections`), and the tip is the crossing of the profile along that axis at
:data:`EDGE_LEVEL` of the way to the background (:func:`_end_edge`), moved back by
:data:`END_OFFSET` times the measured tube width (for a hemispherical end cap the tip point
sits inside the edge in every direction; a flat face is at the edge: ``configs/endoscope.toml:
distal_end``); :func:`_acceptance` gives the confidence and the reason for a rejection.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.vision.config import DetectConfig
from ctendo_cli.vision.numeric import _bilinear, _median, _norm2, _segment_lengths, tube_fwhm_px


def _first_rise(prof: np.ndarray, xs: np.ndarray, i0: np.ndarray, level: np.ndarray, step: int
                ) -> np.ndarray:
    """Per row of ``prof`` (K, S): where it first rises to ``level`` (K,) walking from column
    ``i0`` (K,) by ``step`` (+1 or -1), interpolated linearly in ``xs`` (S,); NaN if never."""
    K, S = prof.shape
    cols = np.arange(S)[None, :]
    ahead = (cols - i0[:, None]) * step > 0
    hit = ahead & (prof >= level[:, None])
    any_hit = hit.any(axis=1)
    # The nearest hit from i0 in the walking direction.
    j = np.where(any_hit, np.argmax(hit, axis=1) if step > 0 else S - 1 - np.argmax(hit[:, ::-1], axis=1), 0)
    i = np.minimum(np.maximum(j - step, 0), S - 1)  # np.clip's wrapper costs 5x this
    rows = np.arange(K)
    pj, pi = prof[rows, j], prof[rows, i]
    f = (level - pi) / (pj - pi + 1e-12)
    x = xs[i] + f * (xs[j] - xs[i])
    return np.where(any_hit, x, np.nan)


def _polyfit(x: np.ndarray, y: np.ndarray, deg: int) -> np.ndarray:
    """Least-squares polynomial (deg + 1,) through points ``x``, ``y`` (N,), N > deg, highest
    power first (``np.polyfit``'s coefficients), by the normal equations: a handful of
    well-spread points, where ``np.polyfit``'s scaling and SVD cost ten times more."""
    a = np.vander(x, deg + 1)
    return np.linalg.solve(a.T @ a, a.T @ y)


def _patch_noise(patch: np.ndarray) -> float:
    """Image noise std of a raw patch: MAD of the diagonal 2 x 2 difference (robust to edges)."""
    # Every other row: a few thousand differences fix the MAD well enough, at half the cost.
    d = patch[1::2, 1:] - patch[:-1:2, :-1]
    return 1.4826 * _median(np.abs(d - _median(d))) / np.sqrt(2.0) + 1e-4


def _cross_sections(sm: np.ndarray, tip: np.ndarray, axis: np.ndarray, r_px: float,
                    ts: np.ndarray) -> tuple[np.ndarray, list, list]:
    """Tube cross-sections across the axis at ``ts`` px from ``tip`` (patch coordinates).

    Returns (K, 2) rows (t, centre offset along the normal) of the profiles where the tube was
    found (a dip within one radius of the axis with both half-contrast edges), their FWHM
    widths (px) and depths (min side level - dip). The centre is the mean of the edges'
    midpoint and the dip's sub-pixel position.
    """
    nrm = np.array([-axis[1], axis[0]])
    half_span = 2.2 * r_px + 3.0
    s_lat = np.arange(-half_span, half_span + 0.01, 0.5)
    core = np.abs(s_lat) <= r_px + 2.0
    i_core = np.flatnonzero(core)
    cu = tip[0] + ts * axis[0]
    cv = tip[1] + ts * axis[1]
    prof = _bilinear(sm, cu[:, None] + s_lat[None] * nrm[0], cv[:, None] + s_lat[None] * nrm[1])
    rows = np.arange(len(ts))
    i0 = i_core[np.argmin(prof[:, core], axis=1)]
    dip = prof[rows, i0]
    bg_l = prof[:, s_lat < -1.6 * r_px].mean(axis=1)
    bg_r = prof[:, s_lat > 1.6 * r_px].mean(axis=1)
    depth = np.minimum(bg_l, bg_r) - dip
    lft = _first_rise(prof, s_lat, i0, dip + 0.5 * (bg_l - dip), -1)
    rgt = _first_rise(prof, s_lat, i0, dip + 0.5 * (bg_r - dip), +1)
    ok = (depth > 0) & np.isfinite(lft) & np.isfinite(rgt)
    # The centre: the mean of the half-depth edges' midpoint and the darkest point (sub-pixel,
    # a parabola through it and its neighbours). A wall touching one side drags that side's
    # edge outward; the dip moves less, but alone it is noisier (dev classic: 41 misses over
    # five sets with the midpoint, 40 with the dip, 38 with the mean).
    j = np.minimum(np.maximum(i0, 1), len(s_lat) - 2)
    y0, y1, y2 = prof[rows, j - 1], prof[rows, j], prof[rows, j + 1]
    curv = y0 - 2.0 * y1 + y2
    shift = np.minimum(np.maximum(0.5 * (y0 - y2) / np.maximum(curv, 1e-9), -1.0), 1.0)
    dip_at = s_lat[j] + np.where(curv > 1e-9, shift, 0.0) * (s_lat[1] - s_lat[0])
    centres = np.column_stack([ts[ok], 0.5 * (0.5 * (lft[ok] + rgt[ok]) + dip_at[ok])])
    return centres, (rgt - lft)[ok].tolist(), depth[ok].tolist()


def _axis_profiles(sm: np.ndarray, tip: np.ndarray, axis: np.ndarray, coef: np.ndarray,
                   ta: np.ndarray, side_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Grey levels along the scope's (curved) axis and beside it: (centre, side), each (T,).

    The centre is the mean of three lines 1 px apart along the fitted axis (``tip + t axis +
    polyval(coef, t) normal``, ``t`` in ``ta`` px); the side level at each ``t`` is the mean of
    the two samples ``side_px`` either side, the background the scope covers there.
    """
    nrm = np.array([-axis[1], axis[0]])
    off = np.polyval(coef, ta)
    lines = np.array([-1.0, 0.0, 1.0, side_px, -side_px])[:, None] + off[None, :]  # (5, T)
    vals = _bilinear(sm, tip[0] + ta[None] * axis[0] + lines * nrm[0],
                     tip[1] + ta[None] * axis[1] + lines * nrm[1])
    centre = (vals[0] + vals[1] + vals[2]) / 3.0
    side = 0.5 * (vals[3] + vals[4])
    return centre, side


def _end_edge(ta: np.ndarray, centre: np.ndarray, side: np.ndarray, shaft: np.ndarray,
              r_px: float, clipped: bool = False) -> tuple[float, float, float]:
    """The end edge along the axis: (t_edge px, shaft darkness, fraction of it lost at the end).

    The profile ``f`` is 0 on the shaft and 1 on plain background (``shaft``: (T,) bool, the
    samples on the shaft):

    - the fraction of the way from the shaft's level (its darkest centre, ``c_in``) to the local
      background beside the axis, ``(centre - c_in) / (side - c_in)``: a dark background that
      clips the scope to black does not raise it, and a wall or rim crossing past the tip
      darkens centre and sides alike;
    - unless the shaft's end is ``clipped`` (black: its darkness against its sides is then only
      a lower bound), at most the fraction of the shaft's darkness (``d_in``, the median of
      side - centre over the shaft) that is lost, ``1 - (side - centre) / d_in``: a shaft that
      runs from a dark background onto a bright one turns lighter but stays as dark against its
      sides, and does not raise it.

    The edge is where ``f`` first crosses :data:`EDGE_LEVEL` of its level past the end
    (``f_out``, the third value; below 1 where a fainter line continues the scope). A low level
    holds the edge near the end cap where a partial cover at the tip, as dark as a clipped
    scope, makes the rise to the background gradual. t_edge is NaN when ``f`` never rises to it.
    """
    i_in = int(np.flatnonzero(shaft)[np.argmin(centre[shaft])])
    c_in = float(centre[i_in])
    d_in = _median(side[shaft] - centre[shaft])
    f = (centre - c_in) / np.maximum(side - c_in, 1e-6)
    if not clipped:
        f = np.minimum(f, 1.0 - (side - centre) / max(d_in, 1e-6))
    f_out = 1.0
    t_edge = np.nan
    for _ in range(2):  # the level, then once more with the level measured past that edge
        level = EDGE_LEVEL * f_out
        up = np.flatnonzero((f[i_in:-1] < level) & (f[i_in + 1:] >= level))
        if not len(up):
            t_edge = np.nan
            break
        i = i_in + int(up[0])
        t_edge = ta[i] + (level - f[i]) / (f[i + 1] - f[i] + 1e-12) * (ta[i + 1] - ta[i])
        past = (ta >= t_edge + r_px) & (ta <= t_edge + r_px + 8.0)
        if not past.any():
            break
        f_out = min(max(_median(f[past]), 0.2), 1.0)
    return t_edge, d_in, f_out


def _clipped_before(patch: np.ndarray, tip: np.ndarray, axis: np.ndarray, nrm: np.ndarray) -> bool:
    """Whether the scope is clipped to black just behind ``tip`` (patch px): at least half of
    the samples 2-6 px behind it, on the axis and 1 px either side, are 0 (bilinear: all four
    pixels around a sample are)."""
    t = np.array([-6.0, -5.0, -4.0, -3.0, -2.0])[:, None]
    lat = np.array([-1.0, 0.0, 1.0])[None, :]
    vals = _bilinear(patch, tip[0] + t * axis[0] + lat * nrm[0], tip[1] + t * axis[1] + lat * nrm[1])
    return bool(np.mean(vals <= 1e-6) >= 0.5)


def refine_tip(image: np.ndarray, branch: np.ndarray, config: DetectConfig
               ) -> tuple[np.ndarray, float, float, np.ndarray, str]:
    """Sub-pixel tip (2,), confidence, measured width (px), axis (2,), reason ("" if accepted).

    ``image``: normalised full-resolution frame, scope dark; ``branch`` (M, 2) the main branch,
    entry -> coarse tip, full-resolution px. The axis is a quadratic through the centres of
    cross-sections behind the tip (or through the branch itself where walls beside the tube
    spoil the cross-sections); the end is the crossing at :data:`EDGE_LEVEL` of the way from the
    shaft to the background beside the axis (:func:`_end_edge`), moved back by
    :data:`END_OFFSET` times the tube's width.
    """
    import cv2

    r_px = config.scope_radius_mm / config.pixel_mm
    k_r = r_px / 3.57  # lengths below were set for the 3 mm scope at 0.42 mm/px
    tip0 = branch[-1]
    # Axis direction from the branch's last ~10 px.
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(branch[::-1]))])
    back = branch[::-1][np.searchsorted(cum, min(10.0, cum[-1]))]
    axis = tip0 - back
    if _norm2(axis) < 1e-6:
        return tip0, 0.0, np.nan, np.full(2, np.nan), "degenerate skeleton"
    axis /= _norm2(axis)
    h, w = image.shape
    R = int(np.ceil(6 * r_px + 20))
    u0, v0 = int(max(tip0[0] - R, 0)), int(max(tip0[1] - R, 0))
    u1, v1 = int(min(tip0[0] + R + 1, w)), int(min(tip0[1] + R + 1, h))
    patch = image[v0:v1, u0:u1]
    sm = cv2.GaussianBlur(patch, (0, 0), 1.0)
    noise_sm = _patch_noise(patch) / (2.0 * np.sqrt(np.pi))  # after the sigma = 1 blur
    org = np.array([u0, v0], dtype=float)
    tip = tip0 - org  # patch coordinates from here on
    br = branch - org
    exp_w = tube_fwhm_px(r_px)
    ts = np.array([-13.0, -10.5, -8.0, -5.5, -3.0]) * k_r
    ta = np.arange(-13.0 * k_r, 4.0 * r_px + 8.0, 0.25)
    width, conf, reason = np.nan, 0.0, ""
    for _ in range(4):  # re-centre while the tip moves (a coarse tip short of a bend)
        nrm = np.array([-axis[1], axis[0]])
        ct, widths, depths = _cross_sections(sm, tip, axis, r_px, ts)
        if len(ct) < 3:
            # Walls beside the tube hide most of its edges: the branch (re-centred on the
            # tube) gives the axis.
            rel = br - tip
            t_b, o_b = rel @ axis, rel @ nrm
            sel = (t_b >= ts[0] - 1.0) & (t_b <= 0.5)
            if sel.sum() < 4 or not widths:
                return tip + org, 0.0, np.nan, axis, "no tube cross-section behind the tip"
            ct = np.column_stack([t_b[sel], o_b[sel]])
            # The width check still needs a measured cross-section (a thin wire is not the scope).
            width, depth = _median(widths), _median(depths)
        else:
            width, depth = _median(widths), _median(depths)
        coef = _polyfit(ct[:, 0], ct[:, 1], 2 if len(ct) >= 4 else 1)
        centre, side = _axis_profiles(sm, tip, axis, coef, ta, 2.2 * r_px)
        shaft = (ta >= ts[0]) & (ta <= ts[-1])
        t_edge, d_in, f_out = _end_edge(ta, centre, side, shaft, r_px,
                                        _clipped_before(patch, tip, axis, nrm))
        if not np.isfinite(t_edge) or d_in <= 0:
            return tip + org, 0.0, width, axis, "no end edge along the axis"
        # The tube's width is known; a measured width far from it means a neighbour touched the
        # cross-sections, so the offset uses the measurement only within a plausible band. Its
        # top is wide: a scope clipped black over a dark background reads up to twice as wide,
        # and its end cap spreads as far past the edge level (1.35, the top before, left such
        # tips 1-3 px long).
        t_tip = t_edge - END_OFFSET[config.distal_end] * min(max(float(width), 0.9 * exp_w),
                                                             2.0 * exp_w)
        new_tip = tip + t_tip * axis + np.polyval(coef, t_tip) * nrm
        tan = axis + np.polyval(np.polyder(coef), t_tip) * nrm
        moved = _norm2(new_tip - tip)
        tip = new_tip
        axis = tan / _norm2(tan)
        conf, reason = _acceptance(depth / noise_sm, width / exp_w, f_out, config)
        if moved < 2.0:
            break
    return tip + org, conf, width, axis, reason


def _acceptance(snr: float, width_ratio: float, end_ratio: float, config: DetectConfig
                ) -> tuple[float, str]:
    """Confidence in [0, 1] and the reason for rejection ("" if accepted) of a refined tip.

    ``snr``: shaft contrast over the smoothed image's noise; ``width_ratio``: measured over
    expected tube width; ``end_ratio``: the darkness lost at the end over the shaft's darkness.
    """
    lo, hi = config.width_tolerance
    width_ok = lo <= width_ratio <= hi
    conf = min(max(float(min(snr / (2 * config.min_contrast_snr), 1.0) * min(end_ratio, 1.0)
                         * (1.0 if width_ok else 0.0)), 0.0), 1.0)
    if snr < config.min_contrast_snr:
        return conf, f"low contrast (snr {snr:.1f})"
    if not width_ok:
        return conf, f"width ratio {width_ratio:.2f} is not the scope's"
    if end_ratio < config.min_end_ratio:
        return conf, f"no clear end (end/shaft contrast {end_ratio:.2f})"
    return conf, ""


#: Tip = end edge (:data:`EDGE_LEVEL` of the way to the background) minus this fraction of the
#: measured FWHM width, per distal end shape (``configs/endoscope.toml: distal_end``).
#: Hemisphere: about 0.5 for the half-way edge of an unblurred cap (both are 0.866 r from the
#: axis), less for a lower level (the edge lies nearer the tip); blur widens the cross-section
#: more than it moves the edge. 0.35 removes the bias measured on simulated frames (the
#: development set, not the held-out one). Flat face: the tip is at the face, which a blurred
#: step puts just past the edge level (EDGE_LEVEL < 0.5 lies on the shaft's side of the step),
#: so the offset is slightly negative; -0.03 was set on flat-end frames of training phantoms.
#: ``benchmarks/eval_tip_offset.py`` measures both on those (dev) and on held-out phantoms
#: (held-out median bias -0.06 px for caps, +0.01 px for faces; the other shape's setting
#: puts the tip about 2.7 px off).
END_OFFSET = {"hemisphere": 0.35, "flat": -0.03}

#: :func:`_end_edge`'s level: the fraction of the way to the background past the end.
EDGE_LEVEL = 0.3
