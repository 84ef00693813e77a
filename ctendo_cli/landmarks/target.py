"""The target, on the plane gamma_p that runs lengthwise through the ostium's canal.

``plan`` keeps the whole path on the plane through the three landmarks; the path fits
through the ostium only where that plane holds the canal's axis (a plane across the canal
cuts it down to a slit). So the plane is fixed first, through the nostril, the ostium and
the canal's axis (the widest route's direction over ``canal_span_mm`` either side of the
ostium), and the target is chosen on it, inside the sinus's chamber:

- ``depth``: ``target_depth_mm`` from the ostium, the point of that arc nearest the canal's
  axis that has ``target_min_clearance_mm`` (where the scope, leaving the canal straight,
  looks over the sinus's walls; the paper's target lies 10-15 mm inside);
- ``clearance``: the chamber's widest point on the plane (the safest place to stop).

Either rule falls back to the widest point on the plane when nothing nearer qualifies.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.landmarks.sinus import Sinus, to_lps
from ctendo_cli.segmentation.sdf import SignedDistanceField

PLANE_STEP_MM = 0.5  # the plane is searched on this grid (the CT's voxels are 0.5-1 mm)


def canal_axis(s: Sinus, ijk_to_lps: np.ndarray, span_mm: float) -> np.ndarray:
    """(3,) unit direction of the route through the neck, pointing into the sinus: the
    principal axis of the route's points within ``span_mm`` of arc either side of the ostium."""
    i_o = (s.neck[1] + s.neck[2]) // 2
    near = np.abs(s.arc_mm - s.arc_mm[i_o]) <= span_mm
    pts = to_lps(ijk_to_lps, s.route_kji[near])
    if len(pts) < 2:
        raise CtendoError("the route through the ostium is too short to give the canal's direction")
    centred = pts - pts.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    toward = to_lps(ijk_to_lps, s.route_kji[:1])[0] - s.ostium_lps  # index 0: the sinus's peak
    return axis if axis @ toward >= 0 else -axis


def choose_target(s: Sinus, field: SignedDistanceField, nostril_lps: np.ndarray, axis: np.ndarray,
                  *, rule: str, depth_mm: float, min_clearance_mm: float, reach_mm: float
                  ) -> np.ndarray:
    """(3,) CT-LPS target on the plane through ``nostril_lps``, the ostium and ``axis``
    (see the module docstring); ``reach_mm`` bounds the search around the ostium."""
    o = s.ostium_lps
    normal = np.cross(o - nostril_lps, axis)
    if np.linalg.norm(normal) < 1e-6:
        raise CtendoError("the ostium's canal points along the line from the nostril: no plane "
                          "through it is defined")
    normal /= np.linalg.norm(normal)
    e1 = axis - (axis @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    x = np.arange(0.0, reach_mm + 1e-9, PLANE_STEP_MM)
    y = np.arange(-reach_mm, reach_mm + 1e-9, PLANE_STEP_MM)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    pts = o + xx.reshape(-1, 1) * e1 + yy.reshape(-1, 1) * e2
    clear = field.distance(pts)
    kji = np.rint(frames.apply(np.linalg.inv(field.ijk_to_lps), pts)[:, ::-1]).astype(int)
    ok = np.all((kji >= 0) & (kji < s.chamber.shape), axis=1)
    in_chamber = np.zeros(len(pts), bool)
    in_chamber[ok] = s.chamber[tuple(kji[ok].T)]
    clear = np.where(in_chamber, clear, -np.inf)
    if not np.isfinite(clear).any():
        raise CtendoError("the plane through the nostril and the ostium's canal does not reach "
                          "into the sinus")
    widest = int(np.argmax(clear))
    if rule == "depth":
        r = np.hypot(xx, yy).ravel()
        ring = (np.abs(r - depth_mm) <= PLANE_STEP_MM / 2) & (clear >= min_clearance_mm)
        if ring.any():
            angle = np.abs(np.arctan2(yy.ravel(), xx.ravel()))
            return pts[np.flatnonzero(ring)[np.argmin(angle[ring])]]
    return pts[widest]
