"""Validity of states and motions on the plane, and the dense 3-D check of a finished path.

Why edges are checked at a spacing tied to a margin
----------------------------------------------------
A valid path keeps clearance >= ``required`` (d_o + scope radius) everywhere, not only at
its samples. The planner tests clearance on the plane's clearance image, whose bilinear
interpolant is L-Lipschitz with L measured on the grid (:class:`PlaneClearance.lipschitz`;
a true distance field has L = 1, interpolation can raise it slightly). If two samples a
distance h apart both have clearance >= ``required + margin``, every point between them is
within h/2 of one of them, so its clearance is >= ``required + margin - L h / 2``. With
``h = 2 margin / L`` that is >= ``required``: no edge dips below the requirement between its
samples, and since ``required > 0`` no edge can cross a wall, a thin septum or a polyp
(any of which would need clearance <= 0 somewhere on the edge). States are tested at the
same ``required + margin`` threshold.

The finished path is then re-checked on the 3-D field itself (:func:`dense_clearance_3d`),
at a spacing far below any wall thickness, so the result never rests on the image alone.
"""

from __future__ import annotations

import math

import numpy as np

from ctendo_cli.planning.plane import PlaneClearance, plane_to_lps
from ctendo_cli.segmentation.sdf import SignedDistanceField


class PlaneValidity:
    """State and motion validity on the plane for a clearance threshold.

    Parameters
    ----------
    clearance : the plane's clearance image.
    required_mm : clearance every point of a valid path must keep (d_o + scope radius).
    margin_mm : extra clearance asked of samples; sets the edge sampling step
        ``h = 2 margin / L`` (see the module docstring).
    """

    def __init__(self, clearance: PlaneClearance, required_mm: float, *, margin_mm: float):
        if margin_mm <= 0:
            raise ValueError("margin_mm must be > 0 (it is what makes sampled edge checks exact)")
        self.clearance = clearance
        self.required_mm = float(required_mm)
        self.margin_mm = float(margin_mm)
        self.threshold_mm = self.required_mm + self.margin_mm
        self.step_mm = 2.0 * self.margin_mm / clearance.lipschitz
        self.n_state_checks = 0
        self.n_motion_checks = 0

    def state_ok(self, x: float, y: float) -> bool:
        self.n_state_checks += 1
        return self.clearance.at(x, y) >= self.threshold_mm

    def motion_ok(self, ax: float, ay: float, bx: float, by: float) -> bool:
        """Whether the straight edge a -> b keeps clearance >= required everywhere."""
        self.n_motion_checks += 1
        length = math.hypot(bx - ax, by - ay)
        n = int(math.ceil(length / self.step_mm)) + 1
        c = self.clearance
        if n <= 24:  # short edges: scalar loop beats numpy's per-call overhead
            thr = self.threshold_mm
            for k in range(n):
                t = k / (n - 1) if n > 1 else 0.0
                if c.at(ax + t * (bx - ax), ay + t * (by - ay)) < thr:
                    return False
            return True
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts = np.array([ax, ay]) * (1.0 - t) + np.array([bx, by]) * t
        return bool(np.all(c(pts) >= self.threshold_mm))

    def polyline_ok(self, xy: np.ndarray) -> bool:
        """Whether every edge of the polyline (N, 2) is a valid motion."""
        pts = densify(xy, self.step_mm)
        return bool(np.all(self.clearance(pts) >= self.threshold_mm))


def densify(xy: np.ndarray, step_mm: float) -> np.ndarray:
    """Points (M, D) along a polyline (N, D) with spacing <= ``step_mm``, vertices included."""
    xy = np.asarray(xy, dtype=float)
    out = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / step_mm)))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.vstack(out)


def dense_clearance_3d(sdf: SignedDistanceField, ct_from_plane: np.ndarray, xy: np.ndarray, *,
                       step_mm: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """3-D clearance along a plane polyline (N, 2) sampled every ``step_mm``.

    Returns (per-vertex clearance (N,), minimum clearance of each edge (N-1,)), mm, from the
    3-D signed distance field (trilinear), not from the plane image.
    """
    xy = np.asarray(xy, dtype=float)
    vertex = sdf.distance(plane_to_lps(ct_from_plane, xy))
    edge_min = np.empty(len(xy) - 1)
    pieces, owners = [], []
    for e, (a, b) in enumerate(zip(xy[:-1], xy[1:])):
        n = max(2, int(math.ceil(np.linalg.norm(b - a) / step_mm)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pieces.append(a + t * (b - a))
        owners.append(np.full(n, e))
    if pieces:
        pts = np.vstack(pieces)
        own = np.concatenate(owners)
        d = sdf.distance(plane_to_lps(ct_from_plane, pts))
        edge_min[:] = np.inf
        np.minimum.at(edge_min, own, d)
    return vertex, edge_min
