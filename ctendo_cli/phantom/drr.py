"""Parallel-beam digitally reconstructed radiographs (DRRs) of a CT and random view directions.

A view is a rotation ``lps_from_view`` (3, 3) whose columns are, in CT-LPS, the image's u axis
(columns, left to right), its v axis (rows, top to bottom) and the beam direction (depth). The
DRR pixel (row r, column c) is the line integral, along the beam, of the linear attenuation
``mu = mu_water * max(1 + HU / 1000, 0)`` (1/mm) over the whole volume through the point
``center + u ex + v ey`` with ``u = (c - (W - 1) / 2) pixel_mm`` and ``v = (r - (H - 1) / 2)
pixel_mm``: unit-less (sum of mu * step mm), >= 0, 0 where the ray meets only air or misses.

The volume is resampled (trilinear, :func:`scipy.ndimage.affine_transform`, order 1) onto a
(v, u, depth) grid in view coordinates with depth step = the smallest voxel spacing, slab by
slab, and summed along depth.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import affine_transform
from scipy.spatial.transform import Rotation


def parallel_drr(volume, lps_from_view: np.ndarray, *, pixel_mm: float,
                 mu_water_per_mm: float = 0.02, size_px: tuple[int, int] | None = None,
                 center_lps: np.ndarray | None = None, slab: int = 16) -> np.ndarray:
    """Parallel-beam DRR (H, W) float32 of ``volume`` (a :class:`~ctendo_cli.io.dicom.CtVolume`).

    Parameters
    ----------
    volume
        ``hu`` (K, J, I) and ``ijk_to_lps`` (4, 4); any orthogonal or oblique grid.
    lps_from_view : (3, 3)
        Rotation; columns u, v and beam axes in LPS.
    pixel_mm
        Detector pixel size (mm) at the iso-plane (parallel beam: no magnification).
    size_px
        (H, W); None covers the projection of the whole volume (odd sizes, centred).
    center_lps
        LPS point imaged at the image centre (``(W - 1) / 2``, ``(H - 1) / 2``); default the
        volume centre.
    slab
        Depth samples resampled at a time (memory: H * W * slab floats).
    """
    R = np.asarray(lps_from_view, float)
    if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ValueError("lps_from_view must be a 3x3 rotation")
    M = np.asarray(volume.ijk_to_lps, float)
    hu = np.asarray(volume.hu)
    K, J, I = hu.shape
    if center_lps is None:
        center_lps = M[:3, :3] @ ((np.array([I, J, K]) - 1) / 2.0) + M[:3, 3]
    c = np.asarray(center_lps, float)
    # voxel-box corners, one voxel out (trilinear support), in view coordinates (u, v, depth)
    corners = np.array([[i, j, k] for i in (-1, I) for j in (-1, J) for k in (-1, K)], float)
    proj = (corners @ M[:3, :3].T + M[:3, 3] - c) @ R
    if size_px is None:
        half = np.abs(proj[:, :2]).max(axis=0) - pixel_mm
        W, H = (2 * max(int(np.ceil(hk / pixel_mm)), 0) + 1 for hk in half)
    else:
        H, W = (int(v) for v in size_px)
    step = float(np.linalg.norm(M[:3, :3], axis=0).min())
    t0 = proj[:, 2].min()
    n = max(int(np.ceil((proj[:, 2].max() - t0) / step)), 1)
    mu = np.float32(mu_water_per_mm) * np.maximum(1.0 + hu.astype(np.float32) / 1000.0, 0.0)
    mu = np.ascontiguousarray(mu, dtype=np.float32)
    # output index (row, col, sample) -> LPS -> voxel (i, j, k) -> array index (k, j, i)
    lps_from_out = np.column_stack([R[:, 1] * pixel_mm, R[:, 0] * pixel_mm, R[:, 2] * step])
    ijk_from_lps = np.linalg.inv(M)
    kji = np.eye(3)[::-1]
    mat = kji @ ijk_from_lps[:3, :3] @ lps_from_out
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    out = np.zeros((H, W), np.float64)
    for s0 in range(0, n, slab):
        ns = min(slab, n - s0)
        ta, tb = t0 + s0 * step, t0 + (s0 + ns) * step
        # (u, v) bounding box of the volume inside this depth slab: its pixels only
        pts = [proj[m, :2] for m in range(8) if ta <= proj[m, 2] <= tb]
        for a, b in edges:
            da, db = proj[a, 2], proj[b, 2]
            for t in (ta, tb):
                if (da - t) * (db - t) < 0:
                    pts.append(proj[a, :2] + (t - da) / (db - da) * (proj[b, :2] - proj[a, :2]))
        if not pts:
            continue
        uv = np.array(pts) / pixel_mm + (np.array([W, H]) - 1) / 2.0
        c0, r0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 1, 0, [W, H])
        c1, r1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 2, 0, [W, H])
        if c1 <= c0 or r1 <= r0:
            continue
        o_lps = c + R @ np.array([(c0 - (W - 1) / 2) * pixel_mm, (r0 - (H - 1) / 2) * pixel_mm,
                                  t0 + (s0 + 0.5) * step])
        offset = kji @ (ijk_from_lps[:3, :3] @ o_lps + ijk_from_lps[:3, 3])
        vals = affine_transform(mu, mat, offset=offset, output_shape=(r1 - r0, c1 - c0, ns),
                                order=1, mode="constant", cval=0.0, prefilter=False,
                                output=np.float32)
        out[r0:r1, c0:c1] += vals.sum(axis=2, dtype=np.float64)
    return (out * step).astype(np.float32)


def _tilt(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return Rotation.from_rotvec(axis * np.deg2rad(rng.uniform(0.0, max_deg))).as_matrix()


def random_view(rng: np.random.Generator, kind: str) -> np.ndarray:
    """A random ``lps_from_view`` rotation (3, 3): columns image u, image v, beam.

    ``"lateral"``: beam along +-LPS x within 15 deg; ``"ap"``: along +-y within 15 deg;
    ``"oblique"``: within 50 deg of a lateral beam; ``"any"``: uniformly random rotation.
    Lateral and AP views start with the image v axis toward the feet (head up in the image).
    """
    down = np.array([0.0, 0.0, -1.0])
    if kind == "any":
        return Rotation.random(random_state=rng).as_matrix()
    if kind in ("lateral", "oblique"):
        beam, max_deg = np.array([1.0, 0.0, 0.0]), 15.0 if kind == "lateral" else 50.0
    elif kind == "ap":
        beam, max_deg = np.array([0.0, 1.0, 0.0]), 15.0
    else:
        raise ValueError(f"unknown view kind {kind!r} (lateral, ap, oblique, any)")
    beam = beam * (1.0 if rng.uniform() < 0.5 else -1.0)
    base = np.column_stack([np.cross(down, beam), down, beam])
    return _tilt(rng, max_deg) @ base
