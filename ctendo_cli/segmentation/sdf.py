"""Queries of a signed distance field sampled on a CT grid: clearance and its gradient.

The field is positive inside the air cavity (distance to the nearest wall, mm) and negative
outside. Queries are in CT-LPS mm and interpolate trilinearly; the gradient is the exact
gradient of that trilinear interpolant, so a first-order prediction
``d(p + dp) ~ d(p) + grad(p) . dp`` is consistent with :meth:`SignedDistanceField.distance`.
Points outside the grid read as ``outside_mm`` (deep in the obstacle) with zero gradient.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli import frames


class SignedDistanceField:
    """Trilinear queries of ``sdf_mm`` (k, j, i) on the grid ``ijk_to_lps`` (4, 4).

    Parameters
    ----------
    sdf_mm : (K, J, I) array
        Signed distance in mm, positive inside the cavity.
    ijk_to_lps : (4, 4)
        Voxel index (i, j, k, 1) to CT-LPS mm. May be oblique; must be invertible.
    outside_mm : float
        Value returned for points outside the grid (default -100 mm: never valid).
    """

    def __init__(self, sdf_mm: np.ndarray, ijk_to_lps: np.ndarray, *, outside_mm: float = -100.0):
        self.values = np.ascontiguousarray(sdf_mm, dtype=np.float32)
        if self.values.ndim != 3 or min(self.values.shape) < 2:
            raise ValueError("sdf_mm must be a 3-D array with at least 2 voxels per axis")
        self.ijk_to_lps = np.asarray(ijk_to_lps, dtype=float)
        self.lps_to_ijk = np.linalg.inv(self.ijk_to_lps)
        self.outside_mm = float(outside_mm)
        self._shape_kji = np.array(self.values.shape)
        K, J, I = self.values.shape
        self._flat = self.values.ravel()
        self._strides = np.array([J * I, I, 1])
        # flat offsets of the 8 cell corners, ordered (dk, dj, di) as c[:, dk, dj, di]
        self._corner_offsets = np.array([dk * J * I + dj * I + di for dk in (0, 1)
                                         for dj in (0, 1) for di in (0, 1)])

    @classmethod
    def from_cavity(cls, cavity) -> "SignedDistanceField":
        """From a :func:`~ctendo_cli.io.artifacts.read_npz` result of a ``ctendo.cavity`` file."""
        return cls(cavity["sdf_mm"], cavity["ijk_to_lps"])

    def _locate(self, points_lps: np.ndarray):
        p = np.atleast_2d(np.asarray(points_lps, dtype=float))
        ijk = frames.apply(self.lps_to_ijk, p)
        kji = ijk[:, ::-1]
        base = np.floor(kji).astype(np.int64)
        inside = np.all((base >= 0) & (base <= self._shape_kji - 2), axis=1)
        base = np.clip(base, 0, self._shape_kji - 2)
        frac = kji - base
        return p, base, frac, inside

    def _corners(self, base: np.ndarray) -> np.ndarray:
        """Values (N, 2, 2, 2) of the 8 corners ``c[:, dk, dj, di]`` of cells ``base`` (N, 3) kji."""
        flat = base @ self._strides
        return self._flat[flat[:, None] + self._corner_offsets].astype(np.float64).reshape(-1, 2, 2, 2)

    def distance(self, points_lps: np.ndarray) -> np.ndarray:
        """Signed distance (N,) mm at points (N, 3) or (3,) CT-LPS."""
        p, base, f, inside = self._locate(points_lps)
        c = self._corners(base)
        fk, fj, fi = f[:, 0, None, None], f[:, 1, None], f[:, 2]
        cj = c[:, 0] * (1 - fk) + c[:, 1] * fk          # (N, 2, 2) over (dj, di)
        ci = cj[:, 0] * (1 - fj) + cj[:, 1] * fj        # (N, 2) over di
        d = ci[:, 0] * (1 - fi) + ci[:, 1] * fi
        return np.where(inside, d, self.outside_mm)

    def distance_and_gradient(self, points_lps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (N,) mm and its gradient (N, 3) (mm/mm, CT-LPS) at points (N, 3)."""
        p, base, f, inside = self._locate(points_lps)
        c = self._corners(base)
        fk, fj, fi = f[:, 0, None, None], f[:, 1, None], f[:, 2]
        # Trilinear interpolation axis by axis, carrying the partial derivatives along.
        ck = c[:, 0] + fk * (c[:, 1] - c[:, 0])           # (N, 2, 2) over (dj, di)
        dk = c[:, 1] - c[:, 0]                            # d/dk, (N, 2, 2)
        cj = ck[:, 0] + fj * (ck[:, 1] - ck[:, 0])        # (N, 2) over di
        dkj = dk[:, 0] + fj * (dk[:, 1] - dk[:, 0])
        dj = ck[:, 1] - ck[:, 0]
        d = cj[:, 0] + fi * (cj[:, 1] - cj[:, 0])
        g_k = dkj[:, 0] + fi * (dkj[:, 1] - dkj[:, 0])
        g_j = dj[:, 0] + fi * (dj[:, 1] - dj[:, 0])
        g_i = cj[:, 1] - cj[:, 0]
        grad_ijk = np.column_stack([g_i, g_j, g_k])  # d distance / d index
        # chain rule: d/dx = d/dijk . dijk/dx, with dijk/dx = lps_to_ijk[:3, :3]
        grad_lps = grad_ijk @ self.lps_to_ijk[:3, :3]
        d = np.where(inside, d, self.outside_mm)
        grad_lps[~inside] = 0.0
        return d, grad_lps


class SdfInBase:
    """A CT-LPS :class:`~ctendo_cli.segmentation.sdf.SignedDistanceField` queried in the base frame.

    Parameters
    ----------
    sdf
        Field in CT-LPS mm.
    ct_from_base : (4, 4)
        The controller's estimate (``ct_from_phantom @ inv(base_from_phantom_est)``).
    """

    def __init__(self, sdf, ct_from_base: np.ndarray):
        self.sdf = sdf
        self.ct_from_base = np.asarray(ct_from_base, dtype=float)
        self._R_base_from_ct = self.ct_from_base[:3, :3].T

    def distance_and_gradient(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, g_ct = self.sdf.distance_and_gradient(frames.apply(self.ct_from_base, points_base))
        return d, g_ct @ self._R_base_from_ct.T

    def distance(self, points_base: np.ndarray) -> np.ndarray:
        return self.sdf.distance(frames.apply(self.ct_from_base, points_base))
