"""Whether a labelled anatomy admits the planar route the scope needs: on the plane through
nostril, ostium and target, a path keeping ``required_clearance_mm`` from the wall
(:func:`check_route`; every phantom is checked before it is returned, and segment-ct's
output is held to it in the tests)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from ctendo_cli import frames
from ctendo_cli.phantom.labels import CAVITY, OUTSIDE
from ctendo_cli.segmentation.distance import signed_distance_mm


@dataclass
class RouteCheck:
    ok: bool
    reasons: list[str]
    nostril_clearance_mm: float
    ostium_clearance_mm: float
    target_clearance_mm: float
    bottleneck_clearance_mm: float   # best achievable min clearance of a planar route
    required_clearance_mm: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (a NaN bottleneck, when no route exists at all, becomes None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def check_route(labels: np.ndarray, ijk_to_lps: np.ndarray, spacing_mm: float,
                landmarks_lps: dict[str, np.ndarray], *, required_clearance_mm: float,
                nostril_clearance_mm: float = 3.0, target_clearance_mm: float = 5.0,
                shaft_radius_mm: float = 1.5, sdf_mm: np.ndarray | None = None) -> RouteCheck:
    """Check the planar-route guarantee on a label volume (see the module docstring).

    Parameters
    ----------
    labels : (K, J, I) uint8
        Truth labels (1 = usable cavity, 0 = outside the body).
    ijk_to_lps : (4, 4)
        Voxel index to CT-LPS mm.
    landmarks_lps : dict
        ``nostril``, ``ostium``, ``target``, each (3,) CT-LPS mm.
    required_clearance_mm
        Minimum 3-D clearance along the route.
    """
    from ctendo_cli.segmentation.sdf import SignedDistanceField

    if sdf_mm is None:
        sdf_mm = signed_distance_mm(labels == CAVITY, spacing_mm)
    field_ = SignedDistanceField(sdf_mm, ijk_to_lps)
    n, o, t = (np.asarray(landmarks_lps[k], float) for k in ("nostril", "ostium", "target"))
    reasons: list[str] = []
    dn, do, dt = (float(field_.distance(q)[0]) for q in (n, o, t))
    if dn < nostril_clearance_mm:
        reasons.append(f"nostril clearance {dn:.2f} mm < {nostril_clearance_mm}")
    if dt < target_clearance_mm:
        reasons.append(f"target clearance {dt:.2f} mm < {target_clearance_mm}")
    # the shaft's line from the nostril forward (-y) and a ring of radius shaft_radius around it
    lps_to_ijk = np.linalg.inv(ijk_to_lps)
    steps = np.arange(0.0, 200.0, spacing_mm / 2)
    ring = [np.zeros(3)] + [shaft_radius_mm * np.array([math.cos(a), 0.0, math.sin(a)])
                            for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)]
    shape = np.array(labels.shape)
    blocked_ray = False
    for off in ring:
        pts = n + off + steps[:, None] * np.array([0.0, -1.0, 0.0])
        kji = np.rint(frames.apply(lps_to_ijk, pts)[:, ::-1]).astype(int)
        inside = np.all((kji >= 0) & (kji < shape), axis=1)
        lab = labels[tuple(kji[inside].T)]
        if np.any((lab != CAVITY) & (lab != OUTSIDE)):
            blocked_ray = True
    if blocked_ray:
        reasons.append("the line from the nostril forward (-y) meets tissue")
    # 2-D grid on the landmark plane
    try:
        ref_from_plane = frames.plane_frame(n, o, t)
    except ValueError:
        reasons.append("landmarks are collinear")
        return RouteCheck(False, reasons, dn, do, dt, float("nan"), required_clearance_mm)
    pl = frames.apply(frames.invert(ref_from_plane), np.stack([n, o, t]))
    step = spacing_mm / 2.0
    lo = pl[:, :2].min(0) - 15.0
    hi = pl[:, :2].max(0) + 15.0
    us = np.arange(lo[0], hi[0] + step, step)
    vs = np.arange(lo[1], hi[1] + step, step)
    U, V = np.meshgrid(us, vs, indexing="ij")
    pts = frames.apply(ref_from_plane, np.column_stack([U.ravel(), V.ravel(), np.zeros(U.size)]))
    clear = field_.distance(pts).reshape(U.shape)

    def cell(q):
        return (int(round((q[0] - us[0]) / step)), int(round((q[1] - vs[0]) / step)))

    cells = [cell(q) for q in pl]

    def connected(thr: float) -> bool:
        free = clear >= thr
        for c in cells:  # the landmarks themselves count as free (their clearance is checked)
            free[c] = True
        lab, _ = ndimage.label(free, structure=np.ones((3, 3)))
        ids = {int(lab[c]) for c in cells}
        return len(ids) == 1 and 0 not in ids

    # bottleneck (maximin) clearance by bisection
    lo_t, hi_t = 0.0, float(min(dn, do, dt, clear.max()))
    if not connected(lo_t):
        bottleneck = float("nan")
    else:
        for _ in range(14):
            mid = 0.5 * (lo_t + hi_t)
            if connected(mid):
                lo_t = mid
            else:
                hi_t = mid
        bottleneck = lo_t
    if not (bottleneck >= required_clearance_mm):
        reasons.append(f"no planar route with clearance >= {required_clearance_mm} mm "
                       f"(best {bottleneck:.2f} mm)")
    if do < required_clearance_mm:
        reasons.append(f"ostium clearance {do:.2f} mm < {required_clearance_mm}")
    return RouteCheck(not reasons, reasons, dn, do, dt, bottleneck, required_clearance_mm)
