"""Reference shortest path on gamma_p by grid search, to measure the planners' optimality.

Dijkstra on the free cells of a fine clearance grid (<= 0.1 mm) with a large neighbourhood
(every step (dx, dy) with max(|dx|, |dy|) <= ``radius_cells`` and gcd 1: 3 cells give 32
directions, whose worst-case metric error is ~1%), then string pulling of the grid path
against the same clearance grid, which removes the remaining zig-zag. The via constraint
matches :func:`~ctendo_cli.planning.planner.plan_path`: the path passes within
``ostium_tolerance_mm`` of the ostium (distances from the nostril and from the target are
added over the cells of that disc).

The result is a valid path, hence an upper bound on the true optimum, within about one grid
step per contact with the wall of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.planning.plane import (PlaneClearance, lps_to_plane, make_plane_frame,
                                       sample_plane_clearance)
from ctendo_cli.planning.postprocess import polyline_length
from ctendo_cli.planning.validity import PlaneValidity
from ctendo_cli.segmentation.sdf import SignedDistanceField


@dataclass
class ReferencePath:
    """``xy`` (M, 2) plane mm of the string-pulled path; lengths mm; ``grid_length_mm`` before
    pulling; ``spacing_mm`` of the grid."""

    xy: np.ndarray
    length_mm: float
    grid_length_mm: float
    spacing_mm: float
    ct_from_plane: np.ndarray


def _offsets(radius: int) -> list[tuple[int, int]]:
    out = []
    for dy in range(0, radius + 1):
        for dx in range(-radius, radius + 1):
            if (dy == 0 and dx <= 0) or math.gcd(abs(dx), dy) != 1:
                continue  # one of each +-pair (the graph is undirected)
            out.append((dx, dy))
    return out


def _grid_graph(free: np.ndarray, spacing_mm: float, radius: int):
    from scipy import sparse

    ny, nx = free.shape
    node = -np.ones(free.shape, dtype=np.int64)
    jj, ii = np.nonzero(free)
    node[jj, ii] = np.arange(len(jj))
    rows, cols, w = [], [], []
    for dx, dy in _offsets(radius):
        m = max(abs(dx), abs(dy))
        j0, j1 = 0, ny - dy
        i0, i1 = max(0, -dx), min(nx, nx - dx)
        ok = free[j0:j1, i0:i1] & free[j0 + dy:j1 + dy, i0 + dx:i1 + dx]
        for k in range(1, 2 * m):  # the cells the step passes over must be free too
            oy = int(round(k * dy / (2 * m)))
            ox = int(round(k * dx / (2 * m)))
            ok &= free[j0 + oy:j1 + oy, i0 + ox:i1 + ox]
        sj, si = np.nonzero(ok)
        sj, si = sj + j0, si + i0
        rows.append(node[sj, si])
        cols.append(node[sj + dy, si + dx])
        w.append(np.full(len(sj), spacing_mm * math.hypot(dx, dy)))
    n = len(jj)
    g = sparse.csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(n, n))
    return g, node, jj, ii


def _pull(xy: np.ndarray, validity: PlaneValidity) -> np.ndarray:
    """String pulling along a dense path: from each kept point, the farthest visible one,
    found by doubling then bisection (visibility along a shortest grid path is monotone
    except at grid scale)."""
    out = [0]
    i, last = 0, len(xy) - 1

    def sees(a: int, b: int) -> bool:
        return validity.motion_ok(xy[a][0], xy[a][1], xy[b][0], xy[b][1])

    while i < last:
        step, good = 1, i + 1
        while i + step <= last and sees(i, i + step):
            good = i + step
            step *= 2
        lo, hi = good, min(i + step, last + 1)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if sees(i, mid):
                lo = mid
            else:
                hi = mid
        out.append(lo)
        i = lo
    return xy[out]


def reference_path(sdf: SignedDistanceField, landmarks_lps: dict[str, np.ndarray], *,
                   required_mm: float, spacing_mm: float = 0.1, ostium_tolerance_mm: float = 1.0,
                   radius_cells: int = 3, min_separation_mm: float = 3.0,
                   min_offset_mm: float = 2.0) -> ReferencePath:
    """Shortest path nostril -> (ostium disc) -> target with clearance >= ``required_mm``.

    Raises :class:`CtendoError` if a landmark is not in the free space or no path exists.
    """
    from scipy.sparse import csgraph

    ct_from_plane = make_plane_frame(landmarks_lps, min_separation_mm=min_separation_mm,
                                     min_offset_mm=min_offset_mm)
    lm_xy = {k: lps_to_plane(ct_from_plane, v)[0] for k, v in landmarks_lps.items()}
    image: PlaneClearance = sample_plane_clearance(
        sdf, ct_from_plane, np.array([lm_xy[k] for k in ("nostril", "ostium", "target")]),
        spacing_mm=spacing_mm, keep_above_mm=required_mm)
    free = image.values >= required_mm
    g, node, jj, ii = _grid_graph(free, spacing_mm, radius_cells)
    gx, gy = image.grid_points()
    cells_xy = np.column_stack([gx[ii], gy[jj]])

    def nearest(xy):
        return int(np.argmin(np.sum((cells_xy - xy) ** 2, axis=1)))

    src = [nearest(lm_xy["nostril"]), nearest(lm_xy["target"])]
    dist, pred = csgraph.dijkstra(g, directed=False, indices=src, return_predecessors=True)
    via = np.nonzero(np.sum((cells_xy - lm_xy["ostium"]) ** 2, axis=1)
                     <= max(ostium_tolerance_mm, spacing_mm) ** 2)[0]
    total = dist[0, via] + dist[1, via]
    if len(via) == 0 or not np.isfinite(total).any():
        raise CtendoError("reference grid search: no path nostril -> ostium -> target")
    best = int(via[np.argmin(total)])

    def chain(row: int) -> list[int]:
        out = [best]
        while pred[row, out[-1]] >= 0:
            out.append(int(pred[row, out[-1]]))
        return out

    first = cells_xy[chain(0)[::-1]]     # nostril -> via
    second = cells_xy[chain(1)]          # via -> target
    first[0], second[-1] = lm_xy["nostril"], lm_xy["target"]
    grid_len = polyline_length(first) + polyline_length(second)
    # a small margin keeps the pulled path valid between its samples (see validity.py)
    v = PlaneValidity(image, required_mm - 0.01, margin_mm=0.01)
    pulled = np.vstack([_pull(first, v), _pull(second, v)[1:]])
    return ReferencePath(pulled, polyline_length(pulled), grid_len, spacing_mm, ct_from_plane)
