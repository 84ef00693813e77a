"""The planning plane gamma_p and the clearance image on it.

The paper keeps the whole path on the plane gamma_p through the nostril, the maxillary sinus
ostium and the target. We plan in that plane's coordinates, ``ct_from_plane =
frames.plane_frame(nostril, ostium, target)`` (origin nostril, x toward the ostium, z normal),
so a planner state is (x, y) mm and the CT-LPS point is ``ct_from_plane @ (x, y, 0, 1)``.

Clearance on the plane is the 3-D signed distance field restricted to it. For fast validity
checks we sample it once on a regular (x, y) grid (:class:`PlaneClearance`) and interpolate
bilinearly; the final path is re-checked against the 3-D field itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.segmentation.sdf import SignedDistanceField


def make_plane_frame(landmarks_lps: dict[str, np.ndarray], *, min_separation_mm: float,
                     min_offset_mm: float, source=None) -> np.ndarray:
    """``ct_from_plane`` (4, 4) of gamma_p from the nostril, ostium and target (CT-LPS mm).

    Raises :class:`CtendoError` (naming ``source``) if two landmarks are closer than
    ``min_separation_mm`` or the target lies within ``min_offset_mm`` of the line through
    the nostril and the ostium: the plane's normal would then be set by clicking noise.
    """
    n, o, t = (np.asarray(landmarks_lps[k], dtype=float) for k in ("nostril", "ostium", "target"))
    for (a, pa), (b, pb) in (((("nostril", n), ("ostium", o))), (("ostium", o), ("target", t)),
                             (("nostril", n), ("target", t))):
        d = float(np.linalg.norm(pb - pa))
        if d < min_separation_mm:
            raise CtendoError(f"landmarks {a!r} and {b!r} are {d:.2f} mm apart (< "
                              f"{min_separation_mm:g} mm): they do not define the plane gamma_p",
                              source)
    u = (o - n) / np.linalg.norm(o - n)
    offset = float(np.linalg.norm(np.cross(u, t - n)))
    if offset < min_offset_mm:
        raise CtendoError(f"landmarks nostril, ostium and target are collinear (the target is "
                          f"{offset:.2f} mm from the nostril-ostium line, < {min_offset_mm:g} mm):"
                          f" they do not define the plane gamma_p", source)
    return frames.plane_frame(n, o, t)


def plane_to_lps(ct_from_plane: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Plane points (N, 2) mm -> CT-LPS (N, 3) mm."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    return frames.apply(ct_from_plane, np.column_stack([xy, np.zeros(len(xy))]))


def lps_to_plane(ct_from_plane: np.ndarray, pts_lps: np.ndarray) -> np.ndarray:
    """CT-LPS points (N, 3) -> plane (x, y) (N, 2), dropping the out-of-plane part."""
    p = frames.apply(frames.invert(ct_from_plane), np.atleast_2d(pts_lps))
    return p[:, :2]


@dataclass
class PlaneClearance:
    """Clearance (mm) of the plane sampled on a grid, bilinear in between.

    Attributes
    ----------
    values : (NY, NX) float64, clearance at (x0 + i g, y0 + j g).
    x0, y0 : plane coordinates (mm) of ``values[0, 0]``.
    spacing_mm : grid step g.
    ct_from_plane : (4, 4).
    lipschitz : bound on the gradient norm of the bilinear interpolant (>= 1), measured on
        the grid: per cell, ``hypot(max |x-differences|, max |y-differences|) / g``. The
        interpolant's x-derivative in a cell is a convex combination of the cell's two
        x-differences / g (likewise y), so this bounds the gradient everywhere.
    """

    values: np.ndarray
    x0: float
    y0: float
    spacing_mm: float
    ct_from_plane: np.ndarray
    lipschitz: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    @property
    def low(self) -> np.ndarray:
        return np.array([self.x0, self.y0])

    @property
    def high(self) -> np.ndarray:
        ny, nx = self.values.shape
        return np.array([self.x0 + (nx - 1) * self.spacing_mm, self.y0 + (ny - 1) * self.spacing_mm])

    def grid_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Plane coordinates (NX,), (NY,) of the grid columns and rows."""
        ny, nx = self.values.shape
        return (self.x0 + self.spacing_mm * np.arange(nx), self.y0 + self.spacing_mm * np.arange(ny))

    def _cells(self, xy: np.ndarray):
        xy = np.atleast_2d(xy)
        fx = (xy[:, 0] - self.x0) * (1.0 / self.spacing_mm)
        fy = (xy[:, 1] - self.y0) * (1.0 / self.spacing_mm)
        ix = fx.astype(np.int64)  # truncation == floor where it matters (inside the grid)
        iy = fy.astype(np.int64)
        inside = (fx >= 0) & (fy >= 0) & (ix <= self._nx2) & (iy <= self._ny2)
        ix[~inside] = 0
        iy[~inside] = 0
        flat = iy * self.values.shape[1] + ix
        v = self._flat
        c00, c01 = v[flat], v[flat + 1]
        c10, c11 = v[flat + self.values.shape[1]], v[flat + self.values.shape[1] + 1]
        return fx - ix, fy - iy, c00, c01, c10, c11, inside

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """Clearance (N,) mm at plane points (N, 2); outside the grid: -100 mm."""
        tx, ty, c00, c01, c10, c11, inside = self._cells(xy)
        c = (c00 + (c01 - c00) * tx) * (1 - ty) + (c10 + (c11 - c10) * tx) * ty
        return np.where(inside, c, -100.0)

    def value_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clearance (N,) and the exact gradient (N, 2) of the bilinear interpolant."""
        tx, ty, c00, c01, c10, c11, inside = self._cells(xy)
        a = c00 + (c01 - c00) * tx
        b = c10 + (c11 - c10) * tx
        c = a + (b - a) * ty
        gx = ((c01 - c00) * (1 - ty) + (c11 - c10) * ty) / self.spacing_mm
        gy = (b - a) / self.spacing_mm
        g = np.column_stack([gx, gy])
        g[~inside] = 0.0
        return np.where(inside, c, -100.0), g

    def at(self, x: float, y: float) -> float:
        """Clearance at one point, without numpy overhead (the OMPL state checker's hot path)."""
        fx = (x - self.x0) / self.spacing_mm
        fy = (y - self.y0) / self.spacing_mm
        ix = int(fx // 1.0)
        iy = int(fy // 1.0)
        if ix < 0 or iy < 0 or ix > self._nx2 or iy > self._ny2:
            return -100.0
        tx = fx - ix
        ty = fy - iy
        r0 = self._rows[iy]
        r1 = self._rows[iy + 1]
        return ((r0[ix] * (1 - tx) + r0[ix + 1] * tx) * (1 - ty)
                + (r1[ix] * (1 - tx) + r1[ix + 1] * tx) * ty)

    def __post_init__(self) -> None:
        self.values = np.ascontiguousarray(self.values, dtype=np.float64)
        self._flat = self.values.ravel()
        self._rows = self.values.tolist()  # python floats: ~5x faster scalar reads than numpy
        self._ny2 = self.values.shape[0] - 2
        self._nx2 = self.values.shape[1] - 2


def _lipschitz_bound(values: np.ndarray, spacing_mm: float, relevant: np.ndarray) -> float:
    dx = np.abs(np.diff(values, axis=1))        # (NY, NX-1)
    dy = np.abs(np.diff(values, axis=0))        # (NY-1, NX)
    cell_dx = np.maximum(dx[:-1], dx[1:])       # (NY-1, NX-1): the two x-edges of each cell
    cell_dy = np.maximum(dy[:, :-1], dy[:, 1:])
    g = np.hypot(cell_dx, cell_dy) / spacing_mm
    rel = relevant[:-1, :-1] | relevant[1:, 1:] | relevant[:-1, 1:] | relevant[1:, :-1]
    return max(1.0, float(g[rel].max())) if rel.any() else 1.0


def _field_on_plane(sdf: SignedDistanceField, ct_from_plane: np.ndarray, xy: np.ndarray
                    ) -> np.ndarray:
    """3-D clearance (N,) at plane points (N, 2): the same trilinear interpolation as
    :meth:`SignedDistanceField.distance` (order-1 spline), done by scipy in C for speed."""
    from scipy import ndimage

    ijk_from_plane = sdf.lps_to_ijk @ ct_from_plane
    # (k, j, i) rows directly: kji = M[::-1, :2] @ xy + t, no homogeneous copies
    kji = ijk_from_plane[2::-1, :2] @ xy.T + ijk_from_plane[2::-1, 3:4]
    hi = (np.array(sdf.values.shape) - 1)[:, None]
    inside = np.all((kji >= 0) & (kji <= hi), axis=0)
    d = ndimage.map_coordinates(sdf.values, kji, order=1, mode="nearest")
    return np.where(inside, d.astype(np.float64), sdf.outside_mm)


def sample_plane_clearance(sdf: SignedDistanceField, ct_from_plane: np.ndarray,
                           must_contain_xy: np.ndarray, *, spacing_mm: float,
                           keep_above_mm: float, coarse_mm: float = 1.0,
                           pad_mm: float = 3.0) -> PlaneClearance:
    """Sample the 3-D field's clearance on the plane where it matters.

    A coarse pass (``coarse_mm``) over the plane's intersection with the CT grid finds where
    the clearance exceeds ``keep_above_mm`` (minus the most it can change within a coarse
    cell); the fine grid (``spacing_mm``) covers that region, the points ``must_contain_xy``
    (N, 2) (the landmarks) and ``pad_mm`` around them. The Lipschitz bound is measured on
    the cells whose clearance exceeds ``keep_above_mm - 1``, where validity is decided.
    """
    K, J, I = sdf.values.shape
    corners = np.array([[i, j, k] for i in (0, I - 1) for j in (0, J - 1) for k in (0, K - 1)],
                       dtype=float)
    c_xy = lps_to_plane(ct_from_plane, frames.apply(sdf.ijk_to_lps, corners))
    lo, hi = c_xy.min(0), c_xy.max(0)
    xs = np.arange(lo[0], hi[0] + coarse_mm, coarse_mm)
    ys = np.arange(lo[1], hi[1] + coarse_mm, coarse_mm)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    d = _field_on_plane(sdf, ct_from_plane, pts)
    keep = d >= keep_above_mm - 2.0 * coarse_mm  # a 1-to-sqrt(3)-Lipschitz field, with slack
    region = np.vstack([pts[keep], np.atleast_2d(must_contain_xy)])
    lo = region.min(0) - pad_mm
    hi = region.max(0) + pad_mm
    fx = np.arange(lo[0], hi[0] + spacing_mm, spacing_mm)
    fy = np.arange(lo[1], hi[1] + spacing_mm, spacing_mm)
    gx, gy = np.meshgrid(fx, fy)
    fine = _field_on_plane(sdf, ct_from_plane, np.column_stack([gx.ravel(), gy.ravel()]))
    values = fine.reshape(gx.shape)
    lip = _lipschitz_bound(values, spacing_mm, values >= keep_above_mm - 1.0)
    return PlaneClearance(values, float(fx[0]), float(fy[0]), float(spacing_mm),
                          np.asarray(ct_from_plane, float), lip)


def nearest_valid_point(clearance: PlaneClearance, xy: np.ndarray, threshold_mm: float
                        ) -> np.ndarray | None:
    """The grid point (2,) nearest to ``xy`` whose clearance is >= ``threshold_mm`` (or None)."""
    gxs, gys = clearance.grid_points()
    jj, ii = np.nonzero(clearance.values >= threshold_mm)
    if len(ii) == 0:
        return None
    cand = np.column_stack([gxs[ii], gys[jj]])
    return cand[int(np.argmin(np.sum((cand - xy) ** 2, axis=1)))]
