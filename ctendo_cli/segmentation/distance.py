"""Signed distance fields of binary masks (mm, anisotropic spacing)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def signed_distance_mm(mask: np.ndarray, spacing_kji_mm) -> np.ndarray:
    """Signed distance (float32, mm) to the wall of ``mask``: + inside, - outside.

    Parameters
    ----------
    mask : (K, J, I) bool
    spacing_kji_mm : (3,) or float
        Voxel size along k, j, i (mm).

    Notes
    -----
    Half-voxel convention: the wall lies half a voxel beyond the outermost voxel centre. A
    voxel whose centre is at Euclidean distance ``e`` from the nearest centre on the other
    side (scipy's ``distance_transform_edt``) gets ``e - h/2`` inside and ``-(e - h/2)``
    outside, with ``h`` the smallest spacing; so the field is scipy's plain
    ``EDT(mask) - EDT(~mask)`` moved toward zero by exactly h/2, and voxels on either side
    of a wall read +h/2 and -h/2.
    """
    mask = np.asarray(mask, dtype=bool)
    sp = np.broadcast_to(np.asarray(spacing_kji_mm, dtype=float), (3,))
    h = float(sp.min())
    d_in = ndimage.distance_transform_edt(mask, sampling=sp).astype(np.float32)
    d_out = ndimage.distance_transform_edt(~mask, sampling=sp).astype(np.float32)
    half = np.float32(h / 2.0)
    out = np.where(mask, d_in - half, half - d_out)
    return out.astype(np.float32, copy=False)
