"""The image-map calibration experiment: radio-opaque beads on a plate lying on gamma_p.

A grid of beads at known phantom-frame positions (x, y, 0) mm is imaged by the TRUE C-arm
(:mod:`ctendo_cli.phantom.setup`); the bead detector's error is Gaussian (``noise_px``) and a few
beads are mis-detected by several pixels (outliers), so the fit of the image -> plane map K
(``ctendo calibrate image-map``) must be robust.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.phantom.setup import Setup


def simulate_image_points(setup: Setup, rng: np.random.Generator, *,
                          region_plane_mm: np.ndarray | None = None, pitch_mm: float = 10.0,
                          noise_px: float = 0.2, n_outliers: int = 3,
                          outlier_px: tuple[float, float] = (4.0, 15.0)) -> dict:
    """Bead correspondences: ``image_px`` (N, 2) detected pixels, ``plane_mm`` (N, 2) truth.

    The grid (``pitch_mm``) covers ``region_plane_mm`` ((M, 2) points to cover, e.g. the planned
    path, plus a 15 mm margin; default the whole field of view) and keeps the beads that project
    inside the image. Also returns ``outlier`` (N,) bool (which beads were mis-detected) and
    ``true_px`` (N, 2), the noise-free projections.
    """
    carm = setup.carm
    if region_plane_mm is not None and len(region_plane_mm):
        r = np.asarray(region_plane_mm, dtype=float)
        lo, hi = r.min(axis=0) - 15.0, r.max(axis=0) + 15.0
    else:
        half = 0.5 * carm.pixel_mm_at_iso * np.array([carm.width_px, carm.height_px])
        centre = setup.phantom_from_carm[:2, 3]
        lo, hi = centre - half, centre + half
    xs = np.arange(np.floor(lo[0] / pitch_mm), np.ceil(hi[0] / pitch_mm) + 1) * pitch_mm
    ys = np.arange(np.floor(lo[1] / pitch_mm), np.ceil(hi[1] / pitch_mm) + 1) * pitch_mm
    gx, gy = np.meshgrid(xs, ys)
    plane = np.column_stack([gx.ravel(), gy.ravel()])
    uv = setup.image_from_phantom_points(np.column_stack([plane, np.zeros(len(plane))]))
    margin = 5.0
    inside = ((uv[:, 0] >= margin) & (uv[:, 0] <= carm.width_px - 1 - margin)
              & (uv[:, 1] >= margin) & (uv[:, 1] <= carm.height_px - 1 - margin))
    plane, uv = plane[inside], uv[inside]
    if len(plane) < 8:
        raise ValueError(f"only {len(plane)} beads fall in the image; widen the region")
    detected = uv + rng.normal(0.0, noise_px, uv.shape)
    outlier = np.zeros(len(uv), dtype=bool)
    k = min(int(n_outliers), len(uv) // 5)
    if k > 0:
        idx = rng.choice(len(uv), size=k, replace=False)
        ang = rng.uniform(0, 2 * np.pi, k)
        mag = rng.uniform(*outlier_px, k)
        detected[idx] += np.column_stack([np.cos(ang), np.sin(ang)]) * mag[:, None]
        outlier[idx] = True
    return {"image_px": detected, "plane_mm": plane, "outlier": outlier, "true_px": uv,
            "noise_px": float(noise_px), "pitch_mm": float(pitch_mm)}
