"""A synthetic corridor: a tube around a planar path, as an SDF on a CT grid.

For tests and benchmarks of the controller without a phantom: the path lies on the phantom
plane (z = 0), straight from the nostril along +x, then a circular bend to a target; the
cavity is a tube of radius ``tube_mm`` around it plus a sphere at the target, open 4 mm in
front of the nostril (the vestibule) and closed beyond (the face). ``ct_from_phantom`` is a
rigid map with an offset and rotations, so frames matter.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli import frames
from ctendo_cli.control.session import distance_to_polyline
from ctendo_cli.segmentation.sdf import SignedDistanceField


def corridor_path(*, straight_mm: float = 40.0, bend_mm: float = 15.0, bend_deg: float = 35.0,
                  step_mm: float = 1.0) -> np.ndarray:
    """Waypoints (N, 2) on the plane: straight along +x, then a circular bend toward +y."""
    xs = np.arange(0.0, straight_mm + 1e-9, step_mm)
    pts = [np.column_stack([xs, np.zeros_like(xs)])]
    ang = np.deg2rad(bend_deg)
    R = bend_mm / ang
    n = max(2, int(np.ceil(bend_mm / step_mm)))
    a = np.linspace(0.0, ang, n + 1)[1:]
    pts.append(np.column_stack([straight_mm + R * np.sin(a), R * (1 - np.cos(a))]))
    return np.vstack(pts)


def corridor_sdf(path_plane: np.ndarray, ct_from_phantom: np.ndarray, *, tube_mm: float = 3.5,
                 target_radius_mm: float = 7.0, spacing_mm: float = 0.5,
                 front_mm: float = 8.0) -> SignedDistanceField:
    """SDF (CT-LPS) of the tube around the path (+ sphere at its end); negative in front of the face.

    The tube starts at x = 0 (the nostril); the region x < 0 (outside the face) is air
    outside the body, which the cavity does not contain (negative SDF), as in a real
    segmentation.
    """
    poly = np.column_stack([path_plane, np.zeros(len(path_plane))])
    lo = poly.min(0) - np.array([front_mm, tube_mm + 3, tube_mm + 3]) - target_radius_mm
    hi = poly.max(0) + tube_mm + 3 + target_radius_mm
    xs = [np.arange(lo[d], hi[d] + spacing_mm, spacing_mm) for d in range(3)]
    # the grid is axis-aligned in the phantom frame; ijk -> phantom -> CT
    I, J, K = (len(x) for x in xs)
    gi, gj, gk = np.meshgrid(np.arange(I), np.arange(J), np.arange(K), indexing="ij")
    ijk = np.column_stack([gi.ravel(), gj.ravel(), gk.ravel()]).astype(float)
    phantom_from_ijk = frames.trans(*lo) @ np.diag([spacing_mm] * 3 + [1.0])
    p = frames.apply(phantom_from_ijk, ijk)
    d = tube_mm - distance_to_polyline(p, poly)
    d = np.maximum(d, target_radius_mm - np.linalg.norm(p - poly[-1], axis=1))
    # the face: 4 mm in front of the nostril landmark (the vestibule is open between);
    # outside the face there is no cavity (air around the head is not the cavity)
    d = np.where(p[:, 0] < -4.0, np.minimum(d, p[:, 0] + 4.0), d)
    vol = d.reshape(I, J, K).transpose(2, 1, 0)  # (k, j, i)
    return SignedDistanceField(vol.astype(np.float32), ct_from_phantom @ phantom_from_ijk)


def default_ct_from_phantom() -> np.ndarray:
    """A CT pose of the corridor's phantom frame (rotated and offset)."""
    return frames.trans(-20.0, -130.0, 40.0) @ frames.rot_x(np.pi / 2) @ frames.rot_z(0.3)
