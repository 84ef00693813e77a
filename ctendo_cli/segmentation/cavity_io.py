"""The one reader of ``cavity.npz`` (``ctendo.cavity/1``, written by segment-ct): every stage
that takes a cavity reads it here, so every check happens once.

Checks (each an exit-1 error naming the file and the array): ``mask`` and ``sdf_mm`` are 3-D
real arrays of one grid (at least 2 voxels each way), ``sdf_mm`` is finite floating point,
``ijk_to_lps`` is an invertible 4 x 4 affine (voxel index -> CT-LPS mm), and the optional
``crop_offset_kji`` / ``source_shape_kji`` are three non-negative integers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import CAVITY, NpzArtifact, affine_array, read_npz


def read_cavity(path: str | Path) -> NpzArtifact:
    """Read and check a cavity file; the arrays are returned as stored (``ijk_to_lps`` float64)."""
    path = Path(path)
    cav = read_npz(path, CAVITY)
    mask, sdf = cav["mask"], cav["sdf_mm"]
    for name, a in (("mask", mask), ("sdf_mm", sdf)):
        if a.ndim != 3 or min(a.shape) < 2:
            raise CtendoError(f"{name}: expected a 3-D grid, got shape {'x'.join(map(str, a.shape))}", path)
    if mask.shape != sdf.shape:
        raise CtendoError(f"mask {'x'.join(map(str, mask.shape))} and sdf_mm "
                          f"{'x'.join(map(str, sdf.shape))} are not on one grid", path)
    if sdf.dtype.kind != "f":
        raise CtendoError(f"sdf_mm: dtype {sdf.dtype}, expected floating point mm", path)
    if not np.all(np.isfinite(sdf)):
        raise CtendoError("sdf_mm: contains NaN or Inf", path)
    if mask.dtype.kind not in "biu" or (mask.dtype.kind != "b" and not np.isin(mask, (0, 1)).all()):
        raise CtendoError(f"mask: expected 0/1 values (dtype {mask.dtype})", path)
    cav.arrays["ijk_to_lps"] = affine_array(path, "ijk_to_lps", cav["ijk_to_lps"])
    for name in ("crop_offset_kji", "source_shape_kji"):
        if name in cav.arrays:
            a = cav[name]
            if a.shape != (3,) or a.dtype.kind not in "iu" or np.any(a < 0):
                raise CtendoError(f"{name}: expected three non-negative integers", path)
    return cav
