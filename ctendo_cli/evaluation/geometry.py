"""Polyline geometry for the evaluation: arc length, resampling, closest-point distances.

All points are (N, 3) float64 in one frame (the robot base in the evaluation), mm.
"""

from __future__ import annotations

import numpy as np

# Closest-point queries are vectorised over (queries x segments); chunk the queries so a
# 1 kHz run of a few minutes against a dense path stays within a few tens of MB.
_CHUNK_ELEMENTS = 1_000_000


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) of the polyline ``points`` (N, 3), starting at 0, mm."""
    p = np.asarray(points, dtype=float)
    if len(p) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def points_at_arc_length(points: np.ndarray, s_mm: np.ndarray) -> np.ndarray:
    """Points (M, 3) on the polyline (N, 3) at arc lengths ``s_mm`` (M,), linear in between.

    Arc lengths outside [0, length] are clamped to the end points.
    """
    p = np.asarray(points, dtype=float)
    s = arc_length(p)
    q = np.clip(np.asarray(s_mm, dtype=float), 0.0, s[-1])
    return np.column_stack([np.interp(q, s, p[:, d]) for d in range(p.shape[1])])


def equally_spaced(points: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points equally spaced by arc length along a polyline, both ends included.

    Returns
    -------
    points : (n, 3)
    s_mm : (n,)
        Their arc lengths from the first point, mm.
    """
    if n < 2:
        raise ValueError("need at least 2 points (the two ends)")
    s = np.linspace(0.0, float(arc_length(points)[-1]), n)
    return points_at_arc_length(points, s), s


def closest_points_on_polyline(queries: np.ndarray, polyline: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query point, the closest point of a polyline (segments, not just vertices).

    Parameters
    ----------
    queries : (M, 3)
    polyline : (N, 3)
        N >= 1; a single point is a degenerate polyline.

    Returns
    -------
    distance_mm : (M,)
    closest : (M, 3)
        The closest point on the polyline.
    s_mm : (M,)
        Arc length of the closest point along the polyline.
    """
    q = np.atleast_2d(np.asarray(queries, dtype=float))
    p = np.atleast_2d(np.asarray(polyline, dtype=float))
    if len(p) == 1:
        p = np.vstack([p, p])
    a, b = p[:-1], p[1:]
    ab = b - a
    len2 = np.einsum("ij,ij->i", ab, ab)
    safe = np.where(len2 > 0, len2, 1.0)
    s_vertex = arc_length(p)
    seg_len = np.sqrt(len2)
    dist = np.empty(len(q))
    closest = np.empty((len(q), 3))
    s_out = np.empty(len(q))
    step = max(1, _CHUNK_ELEMENTS // max(1, len(a)))
    for lo in range(0, len(q), step):
        qc = q[lo:lo + step]
        t = np.einsum("mij,ij->mi", qc[:, None, :] - a[None], ab) / safe
        t = np.clip(np.where(len2 > 0, t, 0.0), 0.0, 1.0)
        c = a[None] + t[..., None] * ab[None]
        d2 = np.einsum("mij,mij->mi", qc[:, None, :] - c, qc[:, None, :] - c)
        k = np.argmin(d2, axis=1)
        rows = np.arange(len(qc))
        dist[lo:lo + step] = np.sqrt(d2[rows, k])
        closest[lo:lo + step] = c[rows, k]
        s_out[lo:lo + step] = s_vertex[k] + t[rows, k] * seg_len[k]
    return dist, closest, s_out


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two polylines (vertices of each to the other), mm."""
    d_ab = closest_points_on_polyline(a, b)[0]
    d_ba = closest_points_on_polyline(b, a)[0]
    return float(max(d_ab.max(initial=0.0), d_ba.max(initial=0.0)))
