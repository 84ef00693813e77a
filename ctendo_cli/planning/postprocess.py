"""Post-processing of a planner's polyline on the plane: shortcut, smooth, resample, curvature.

Every step keeps the path valid for the same :class:`PlaneValidity`; the caller re-checks the
result on the 3-D field. All steps are deterministic (no randomness, fixed iteration counts).
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.planning.validity import PlaneValidity, densify


def polyline_length(xy: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def shortcut(xy: np.ndarray, validity: PlaneValidity, *, densify_mm: float = 2.0) -> np.ndarray:
    """Shortest sub-polyline through the path's own points (dynamic programming).

    The polyline is densified to ``densify_mm`` so that shortcuts may start and end inside
    the planner's long edges; then ``best[j] = min over i < j of best[i] + |p_i p_j|`` over
    the edges that pass :meth:`PlaneValidity.motion_ok`. Unlike greedy string pulling this
    cannot be lured to a far, badly placed vertex. The result is valid whenever the input is.
    """
    pts = densify(xy, densify_mm)
    n = len(pts)
    best = np.full(n, np.inf)
    prev = np.zeros(n, dtype=int)
    best[0] = 0.0
    for j in range(1, n):
        # try far predecessors first: the first valid one usually wins, so bound the scan
        d = np.linalg.norm(pts[:j] - pts[j], axis=1)
        order = np.argsort(best[:j] + d)
        for i in order:
            cand = best[i] + d[i]
            if cand >= best[j]:
                break
            if i == j - 1 or validity.motion_ok(pts[i][0], pts[i][1], pts[j][0], pts[j][1]):
                best[j] = cand
                prev[j] = i
                break
    out = [n - 1]
    while out[-1] != 0:
        out.append(prev[out[-1]])
    return pts[out[::-1]]


def resample(xy: np.ndarray, step_mm: float) -> np.ndarray:
    """Points (M, 2) at equal arc length (<= ``step_mm``) along a polyline, ends kept."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    xy = xy[keep]
    s = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-12])])
    n = max(2, int(np.ceil(s[-1] / step_mm - 1e-9)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])])


def relax(xy: np.ndarray, validity: PlaneValidity, *, fixed: list[tuple[int, np.ndarray, float]],
          spacing_mm: float = 0.5, iterations: int = 150, weight: float = 0.4,
          extra_mm: float = 0.05, levels: int = 3) -> np.ndarray:
    """Multi-resolution :func:`relax_level`: ``levels`` passes at spacings ``spacing_mm *
    2**(levels-1) ... spacing_mm`` (a coarse string straightens in few iterations; spacings
    stay below 2 * threshold, the narrowest an obstacle plus its clearance zone can be, so
    the string cannot jump across an obstacle)."""
    p = np.asarray(xy, dtype=float)
    for lev in reversed(range(levels)):
        sp = min(spacing_mm * 2 ** lev, validity.threshold_mm)
        p = relax_level(p, validity, fixed=fixed, spacing_mm=sp, iterations=iterations,
                        weight=weight, extra_mm=extra_mm)
    return p


def relax_level(xy: np.ndarray, validity: PlaneValidity, *,
                fixed: list[tuple[int, np.ndarray, float]], spacing_mm: float = 0.5,
                iterations: int = 150, weight: float = 0.4, extra_mm: float = 0.05,
                tol_mm: float = 2e-3) -> np.ndarray:
    """Smooth a valid polyline by Laplacian steps projected back onto the clearance constraint.

    Each iteration moves interior points toward the mean of their neighbours (this shortens
    the path and rounds its corners) and then pushes any point whose image clearance fell
    below ``threshold + extra_mm`` back along the clearance gradient. The result wraps
    around obstacles at the clearance limit, as a shortest path does, with its corners
    rounded to the curvature the free space allows. ``fixed`` lists ``(which, centre,
    radius)``: a point held within ``radius`` mm of ``centre``; ``which`` is 0 (the first
    point), -1 (the last) or anything else for the interior point nearest to ``centre``
    (the ostium, held within its tolerance).

    Returns the smoothed polyline (resampled at ``spacing_mm``); the caller validates it.
    """
    c = validity.clearance
    thr = validity.threshold_mm + extra_mm
    p = resample(xy, spacing_mm)
    anchors = _anchor_indices(p, fixed)
    length = polyline_length(p)
    for it in range(iterations):
        lap = 0.5 * (p[:-2] + p[2:]) - p[1:-1]
        p[1:-1] += weight * lap
        for _ in range(2):  # two projection passes: one Newton step can undershoot
            d = c(p)
            low = d < thr
            if not low.any():
                break
            _, g = c.value_and_gradient(p[low])
            gn2 = np.maximum(np.sum(g * g, axis=1), 1e-6)
            p[low] += ((thr - d[low]) / gn2)[:, None] * g
        for idx, (_, centre, radius) in zip(anchors, fixed):
            off = p[idx] - centre
            r = float(np.hypot(*off))
            if r > radius:
                p[idx] = centre + off * (radius / r) if radius > 0 else centre
        if it % 15 == 14:  # keep the spacing even (points drift along the path)
            p = resample(p, spacing_mm)
            anchors = _anchor_indices(p, fixed)
        elif it % 5 == 4:
            now = polyline_length(p)
            if abs(length - now) < tol_mm:
                break  # converged (a data-dependent, not a clock-dependent, stop)
            length = now
    return p


def _anchor_indices(p: np.ndarray, fixed: list[tuple[int, np.ndarray, float]]) -> list[int]:
    out = []
    for idx, centre, _ in fixed:
        if idx == 0:
            out.append(0)
        elif idx == -1:
            out.append(len(p) - 1)
        else:
            out.append(int(np.argmin(np.sum((p[1:-1] - centre) ** 2, axis=1))) + 1)
    return out


def curvature(xy: np.ndarray) -> np.ndarray:
    """Curvature (N,) 1/mm of a polyline (N, 2) by the three-point (Menger) formula.

    kappa_i = 4 area(p_{i-1}, p_i, p_{i+1}) / (|a| |b| |c|), exact for points on a circle;
    the two end points take their neighbour's value.
    """
    xy = np.asarray(xy, dtype=float)
    if len(xy) < 3:
        return np.zeros(len(xy))
    a = xy[1:-1] - xy[:-2]
    b = xy[2:] - xy[1:-1]
    cc = xy[2:] - xy[:-2]
    cross = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])  # = 2 * area
    denom = (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * np.linalg.norm(cc, axis=1))
    k = np.where(denom > 1e-12, 2.0 * cross / np.maximum(denom, 1e-12), 0.0)
    return np.concatenate([[k[0]], k, [k[-1]]])
