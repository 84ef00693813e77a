"""The shapes the randomised X-ray generator (:mod:`ctendo_cli.phantom.xray_random`) draws in
line-integral space: scope centrelines (the kinematic model's, random smooth curves), the
chord of a tube along a centreline, anti-aliased lines. Lengths in mm where named so, else px;
(u, v) pixel coordinates, pixel centres at integers.
"""

from __future__ import annotations

import numpy as np


def kinematic_centreline(rng: np.random.Generator, endoscope) -> np.ndarray:
    """(N, 3) mm: a random pose of the endoscope model, mount -> tip, tip at the origin frame.

    A straight shaft, the notched section bent by random yaw and pitch within the bend limit,
    the wrist's two joints within theirs (``EndoscopeConfig``); each step 0.5 mm.
    """
    step = 0.5
    pts = [np.zeros(3)]
    R = np.eye(3)

    def advance(length: float) -> None:
        for _ in range(max(int(round(length / step)), 1)):
            pts.append(pts[-1] + R[:, 2] * (length / max(int(round(length / step)), 1)))

    def rot(axis: int, ang: float) -> np.ndarray:
        c, s = np.cos(ang), np.sin(ang)
        m = np.eye(3)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m

    advance(rng.uniform(20.0, endoscope.shaft_length_mm))
    lim = np.deg2rad(endoscope.bend_limit_deg) * 1.1
    yaw, pitch = rng.uniform(-lim, lim) * rng.random(), rng.uniform(-lim, lim) * rng.random() ** 2
    n = endoscope.n_notch_pairs * 2
    for _ in range(n):
        R = R @ rot(1, yaw / n) @ rot(0, pitch / n)
        advance(endoscope.flexible_length_mm / n)
    advance(endoscope.wrist_d_c_mm)
    wl = np.deg2rad(endoscope.wrist_limit_deg)
    R = R @ rot(0, rng.uniform(-wl, wl)) @ rot(1, rng.uniform(-wl, wl))
    advance(endoscope.wrist_d_f_mm)
    return np.array(pts)


def random_curve_2d(rng: np.random.Generator, length_mm: float) -> np.ndarray:
    """(N, 2) mm: a smooth curve from the origin along +x with a random curvature profile
    (straight shaft, then up to ~150 deg of total turn, sometimes S-shaped), 0.5 mm steps."""
    n = max(int(length_mm / 0.5), 4)
    s = np.linspace(0, 1, n)
    k = np.zeros(n)
    start = rng.uniform(0.3, 0.95)
    for _ in range(int(rng.integers(1, 4))):
        c, wid = rng.uniform(start, 1.0), rng.uniform(0.03, 0.3)
        k += rng.normal(0, 1) * np.exp(-0.5 * ((s - c) / wid) ** 2)
    k *= (s > start)
    total = rng.uniform(0, 2.6)
    if np.abs(k).sum() > 0:
        k *= total / (np.abs(k).sum() / n * 1.0) / n
    th = np.cumsum(k)
    return np.column_stack([np.cumsum(np.cos(th)), np.cumsum(np.sin(th))]) * (length_mm / n)


def tube_integral(shape: tuple[int, int], centre_px: np.ndarray, radius_px: float, *,
                  chord_gain: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(chord (H, W) float32 in px, footprint (H, W) bool)`` of a tube along ``centre_px``
    (N, 2), the last point the centre of its distal end.

    The chord is ``2 sqrt(r^2 - d^2)`` with ``d`` the distance to the densely resampled
    centreline, so the end is a hemisphere.
    ``chord_gain`` (N,) scales it per centreline point (foreshortening, denser parts).
    """
    from scipy.spatial import cKDTree

    h, w = shape
    seg = np.linalg.norm(np.diff(centre_px, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    ss = np.arange(0.0, s[-1], 0.25)
    ss = np.append(ss, s[-1])
    dense = np.column_stack([np.interp(ss, s, centre_px[:, k]) for k in range(2)])
    gain = np.interp(ss, s, chord_gain) if chord_gain is not None else None
    inside = ((dense[:, 0] > -radius_px - 2) & (dense[:, 0] < w + radius_px + 2)
              & (dense[:, 1] > -radius_px - 2) & (dense[:, 1] < h + radius_px + 2))
    chord = np.zeros(shape, np.float32)
    mask = np.zeros(shape, bool)
    if not inside.any():
        return chord, mask
    lo = np.maximum(np.floor(dense[inside].min(0) - radius_px - 1), 0).astype(int)
    hi = np.minimum(np.ceil(dense[inside].max(0) + radius_px + 2), [w, h]).astype(int)
    vv, uu = np.mgrid[lo[1]:hi[1], lo[0]:hi[0]]
    q = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    tree = cKDTree(dense)
    d, idx = tree.query(q, distance_upper_bound=radius_px + 0.5)
    near = np.isfinite(d)
    d, idx, q = d[near], idx[near], q[near]
    c = 2.0 * np.sqrt(np.maximum(radius_px ** 2 - d ** 2, 0.0))
    if gain is not None:
        c *= gain[idx]
    qi = q.astype(int)
    chord[qi[:, 1], qi[:, 0]] = c
    mask[qi[:, 1], qi[:, 0]] = d <= radius_px
    return chord, mask


def polyline_canvas(shape: tuple[int, int], pts_px: list[np.ndarray], thickness_px: float,
                     closed: bool = False) -> np.ndarray:
    """Anti-aliased line drawing (H, W) float32 in [0, 1] at 4x supersampling."""
    import cv2

    h, w = shape
    s = 4
    canvas = np.zeros((h * s, w * s), np.uint8)
    t = max(int(round(thickness_px * s)), 1)
    for p in pts_px:
        q = np.round((np.asarray(p) + 0.5) * s - 0.5).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(canvas, [q], closed, 255, t, cv2.LINE_AA)
    return cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
