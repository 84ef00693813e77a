"""A small synthetic sinonasal cavity with an exact-enough distance field, for planner tests.

A nasal passage (box, running posteriorly along +y LPS), a cylindrical ostium channel leaving
its lateral wall along +x, and an ellipsoidal maxillary sinus. Optional: a polyp sphere in the
passage, or a blocked ostium. The field is the Euclidean distance transform of the mask, as
a segmentation would make it.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

LANDMARKS = {
    "nostril": np.array([0.0, -36.0, 0.0]),
    "ostium": np.array([8.0, 0.0, 4.0]),
    "target": np.array([26.0, 6.0, 2.0]),
}


def make_cavity(*, spacing_mm: float = 0.5, blocked: bool = False, polyp: bool = False):
    """Return (mask (K,J,I) uint8, sdf_mm (K,J,I) float32, ijk_to_lps (4,4), landmarks)."""
    lo = np.array([-8.0, -44.0, -16.0])
    hi = np.array([42.0, 24.0, 18.0])
    n = np.ceil((hi - lo) / spacing_mm).astype(int) + 1
    x = lo[0] + spacing_mm * np.arange(n[0])
    y = lo[1] + spacing_mm * np.arange(n[1])
    z = lo[2] + spacing_mm * np.arange(n[2])
    Z, Y, X = np.meshgrid(z, y, x, indexing="ij")  # (k, j, i)
    passage = (np.abs(X) <= 4.5) & (Y >= -42.0) & (Y <= 20.0) & (np.abs(Z) <= 12.0)
    channel = ((Y - 0.0) ** 2 + (Z - 4.0) ** 2 <= 3.8 ** 2) & (X >= 0.0) & (X <= 16.0)
    sinus = (((X - 26.0) / 13.0) ** 2 + ((Y - 5.0) / 14.0) ** 2 + ((Z - 1.0) / 13.0) ** 2) <= 1.0
    mask = passage | channel | sinus
    if blocked:
        mask &= ~((X >= 11.0) & (X <= 13.0) & ((Y ** 2 + (Z - 4.0) ** 2) <= 16.0))
    if polyp:
        mask &= ((X - 4.5) ** 2 + (Y + 15.0) ** 2 + (Z - 2.0) ** 2) > 3.0 ** 2
    d_in = ndimage.distance_transform_edt(mask) - 0.5
    d_out = ndimage.distance_transform_edt(~mask) - 0.5
    sdf = np.where(mask, d_in, -d_out) * spacing_mm
    ijk_to_lps = np.diag([spacing_mm, spacing_mm, spacing_mm, 1.0])
    ijk_to_lps[:3, 3] = lo
    return mask.astype(np.uint8), sdf.astype(np.float32), ijk_to_lps, {k: v.copy() for k, v in LANDMARKS.items()}


def dense_segment_clearance(sdf, pts_lps: np.ndarray, step_mm: float = 0.01):
    """Independent check: min 3-D clearance over the polyline's vertices and segments."""
    out = [sdf.distance(pts_lps).min()]
    for a, b in zip(pts_lps[:-1], pts_lps[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_mm)) + 1)
        t = np.linspace(0, 1, n)[:, None]
        out.append(sdf.distance(a + t * (b - a)).min())
    return float(min(out))
