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
        # CT-LPS mm to the array index (k, j, i): the query frame of query_kji
        self.lps_to_kji = self.lps_to_ijk[[2, 1, 0, 3]]
        self.outside_mm = float(outside_mm)
        self._max_base_kji = np.array(self.values.shape) - 2  # last cell's corner index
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

    def query_kji(self, kji: np.ndarray, *, gradient: bool
                  ) -> tuple[np.ndarray, np.ndarray | None]:
        """Distance (N,) mm at array coordinates ``kji`` (N, 3) and, with ``gradient``, its
        gradient (N, 3) per index step along (k, j, i); zero off the grid.

        The one interpolation code path: :meth:`distance`, :meth:`distance_and_gradient` and
        :class:`SdfInBase` map their points to index space with one affine and land here.
        """
        base = np.floor(kji).astype(np.int64)
        inside = np.all((base >= 0) & (base <= self._max_base_kji), axis=1)
        np.clip(base, 0, self._max_base_kji, out=base)
        f = kji - base
        c = self._flat[(base @ self._strides)[:, None] + self._corner_offsets].astype(np.float64)
        c = c.reshape(-1, 2, 2, 2)  # c[:, dk, dj, di]
        fk, fj, fi = f[:, 0, None, None], f[:, 1, None], f[:, 2]
        # Trilinear interpolation axis by axis, carrying the partial derivatives along.
        dk = c[:, 1] - c[:, 0]                            # d/dk, (N, 2, 2) over (dj, di)
        ck = c[:, 0] + fk * dk
        dj = ck[:, 1] - ck[:, 0]                          # d/dj, (N, 2) over di
        cj = ck[:, 0] + fj * dj
        d = cj[:, 0] + fi * (cj[:, 1] - cj[:, 0])
        d[~inside] = self.outside_mm
        if not gradient:
            return d, None
        dkj = dk[:, 0] + fj * (dk[:, 1] - dk[:, 0])
        grad = np.empty((len(d), 3))
        grad[:, 0] = dkj[:, 0] + fi * (dkj[:, 1] - dkj[:, 0])
        grad[:, 1] = dj[:, 0] + fi * (dj[:, 1] - dj[:, 0])
        grad[:, 2] = cj[:, 1] - cj[:, 0]
        grad[~inside] = 0.0
        return d, grad

    def distance(self, points_lps: np.ndarray) -> np.ndarray:
        """Signed distance (N,) mm at points (N, 3) or (3,) CT-LPS."""
        kji = frames.apply(self.lps_to_kji, np.atleast_2d(np.asarray(points_lps, dtype=float)))
        return self.query_kji(kji, gradient=False)[0]

    def distance_and_gradient(self, points_lps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (N,) mm and its gradient (N, 3) (mm/mm, CT-LPS) at points (N, 3)."""
        to_kji = self.lps_to_kji
        kji = frames.apply(to_kji, np.atleast_2d(np.asarray(points_lps, dtype=float)))
        d, g_kji = self.query_kji(kji, gradient=True)
        # chain rule: d/dx = d/dkji . dkji/dx
        return d, g_kji @ to_kji[:3, :3]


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
        # base -> array index in one affine (one matrix product per query, every tick)
        self._kji_from_base = sdf.lps_to_kji @ self.ct_from_base
        self._dkji_dbase = np.ascontiguousarray(self._kji_from_base[:3, :3])

    def distance_and_gradient(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, g_kji = self.sdf.query_kji(frames.apply(self._kji_from_base, points_base), gradient=True)
        return d, g_kji @ self._dkji_dbase

    def distance(self, points_base: np.ndarray) -> np.ndarray:
        return self.sdf.query_kji(frames.apply(self._kji_from_base, points_base), gradient=False)[0]
