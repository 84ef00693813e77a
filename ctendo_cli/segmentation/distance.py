"""Signed distance fields of binary masks (mm, anisotropic spacing)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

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

    The inside distances are computed in the mask's bounding box grown by one voxel only:
    an inside voxel's nearest outside voxel always lies in that box (the ring around the
    mask's box is all outside, and projecting any farther voxel onto the box brings it
    closer), so the values equal the whole-grid transform. The two transforms run in two
    threads (scipy's feature transform releases the GIL).
    """
    mask = np.asarray(mask, dtype=bool)
    sp = np.broadcast_to(np.asarray(spacing_kji_mm, dtype=float), (3,)).copy()
    half = np.float32(float(sp.min()) / 2.0)
    box = _grown_bbox(mask)
    if box is None or mask.all():
        # no wall inside the grid: scipy's convention for a transform without features
        d_in = ndimage.distance_transform_edt(mask, sampling=sp).astype(np.float32)
        d_out = ndimage.distance_transform_edt(~mask, sampling=sp).astype(np.float32)
        return np.where(mask, d_in - half, half - d_out).astype(np.float32, copy=False)
    sub = mask[box]
    with ThreadPoolExecutor(max_workers=2) as ex:
        fut_in = ex.submit(_edt_mm, sub, sp)
        out = _edt_mm(~mask, sp)  # distance of every voxel to the nearest inside voxel
        d_in = fut_in.result()
    # outside: -(d_out - h/2); inside voxels (d_out 0) are overwritten below
    np.subtract(half, out, out=out)
    region = out[box]
    np.copyto(region, d_in - half, where=sub)
    return out


def _grown_bbox(mask: np.ndarray) -> tuple[slice, ...] | None:
    """Slices of ``mask``'s bounding box grown by one voxel (clipped to the grid)."""
    sl = []
    for ax in range(mask.ndim):
        hit = np.flatnonzero(np.any(mask, axis=tuple(a for a in range(mask.ndim) if a != ax)))
        if len(hit) == 0:
            return None
        sl.append(slice(max(int(hit[0]) - 1, 0), min(int(hit[-1]) + 2, mask.shape[ax])))
    return tuple(sl)


def _edt_mm(mask: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """scipy's Euclidean distance transform (mm) of ``mask``, as float32.

    From the feature transform, with the distances summed per axis in float32: no float64
    index grids (scipy's own distance step builds three), the same values to float32
    rounding.
    """
    ft = ndimage.distance_transform_edt(mask, sampling=sp, return_distances=False,
                                        return_indices=True)
    out: np.ndarray | None = None
    for ax in range(mask.ndim):
        shape = [1] * mask.ndim
        shape[ax] = mask.shape[ax]
        d = np.subtract(ft[ax], np.arange(mask.shape[ax], dtype=ft.dtype).reshape(shape),
                        dtype=np.float32)
        d *= np.float32(sp[ax])
        d *= d
        out = d if out is None else np.add(out, d, out=out)
    assert out is not None
    return np.sqrt(out, out=out)
