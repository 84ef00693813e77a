"""The image mapping K of the paper (eq. 5): C-arm image pixels -> the plane gamma_p.

The paper maps a pixel (u, v) to (x, y) on gamma_p with a calibrated coefficient matrix.
A central projection of a plane is exactly a plane-to-plane homography, so we fit the 3x3
``plane_from_image`` (``[x, y, 1]^T ~ H [u, v, 1]^T``; x, y mm in the plane frame) from
point correspondences: Hartley-normalised DLT inside RANSAC (threshold on the
reprojection error in pixels), then a DLT refit on the inliers and a Gauss-Newton polish of
the symmetric transfer error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError


@dataclass(frozen=True)
class ImageMap:
    """Homography from image pixels (u, v) to plane coordinates (x, y) mm on gamma_p."""

    plane_from_image: np.ndarray  # (3, 3)

    def to_plane(self, uv: np.ndarray) -> np.ndarray:
        """Plane points (N, 2) mm of pixels (N, 2)."""
        return _apply(self.plane_from_image, uv)

    def to_image(self, xy: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of plane points (N, 2) mm."""
        return _apply(np.linalg.inv(self.plane_from_image), xy)

    def mm_per_pixel(self, uv: np.ndarray) -> float:
        """Local scale sqrt(|det d(xy)/d(uv)|) at pixel ``uv`` (2,), mm per px."""
        H = self.plane_from_image
        u, v = np.asarray(uv, dtype=float).reshape(2)
        w = H[2, 0] * u + H[2, 1] * v + H[2, 2]
        x, y = _apply(H, [[u, v]])[0]
        J = np.array([[H[0, 0] - x * H[2, 0], H[0, 1] - x * H[2, 1]],
                      [H[1, 0] - y * H[2, 0], H[1, 1] - y * H[2, 1]]]) / w
        return float(np.sqrt(abs(np.linalg.det(J))))


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.atleast_2d(np.asarray(pts, dtype=float))
    h = p @ H[:, :2].T + H[:, 2]
    return h[:, :2] / h[:, 2:3]


def _normaliser(p: np.ndarray) -> np.ndarray:
    """Hartley: centroid to the origin, mean distance sqrt(2)."""
    c = p.mean(axis=0)
    d = np.mean(np.linalg.norm(p - c, axis=1))
    s = np.sqrt(2.0) / max(d, 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def dlt_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Normalised DLT: ``dst ~ H src`` from >= 4 point pairs (N, 2); H scaled to H[2, 2] = 1."""
    Ts, Td = _normaliser(src), _normaliser(dst)
    s = _apply(Ts, src)
    d = _apply(Td, dst)
    n = len(s)
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = s, 1.0
    A[0::2, 6:8] = -d[:, :1] * s
    A[0::2, 8] = -d[:, 0]
    A[1::2, 3:5], A[1::2, 5] = s, 1.0
    A[1::2, 6:8] = -d[:, 1:2] * s
    A[1::2, 8] = -d[:, 1]
    _, _, Vt = np.linalg.svd(A)
    Hn = Vt[-1].reshape(3, 3)
    H = np.linalg.inv(Td) @ Hn @ Ts
    return H / H[2, 2]


def _reproj_px(H: np.ndarray, image_px: np.ndarray, plane_mm: np.ndarray) -> np.ndarray:
    """Pixel distance between the measured pixels and the plane points mapped to the image."""
    return np.linalg.norm(_apply(np.linalg.inv(H), plane_mm) - image_px, axis=1)


def _degenerate(p: np.ndarray) -> bool:
    """Three of four sample points (nearly) collinear: no homography."""
    for i in range(4):
        q = np.delete(p, i, axis=0)
        a, b = q[1] - q[0], q[2] - q[0]
        if abs(a[0] * b[1] - a[1] * b[0]) < 1e-6 * (np.dot(a, a) + np.dot(b, b) + 1e-12):
            return True
    return False


def fit_image_map(image_px: np.ndarray, plane_mm: np.ndarray, *, ransac_threshold_px: float = 1.5,
                  iterations: int = 500, seed: int = 0) -> tuple[ImageMap, dict]:
    """Fit the pixel -> plane homography with RANSAC and outlier rejection.

    Parameters
    ----------
    image_px : (N, 2)
        Pixel coordinates (u, v) of points of known position on gamma_p.
    plane_mm : (N, 2)
        Their (x, y) mm in the plane frame.
    ransac_threshold_px
        Inlier threshold on the reprojection error, px.

    Returns
    -------
    image_map, report
        ``report``: reprojection RMSE / median / max in px and mm over the inliers,
        ``mm_per_pixel`` at the inliers' centroid, inlier count and outlier indices.

    Raises
    ------
    ValueError
        Fewer than 4 correspondences, or no 4 non-degenerate points agree.
    """
    uv = np.asarray(image_px, dtype=float)
    xy = np.asarray(plane_mm, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2 or uv.shape != xy.shape:
        raise ValueError("image_px and plane_mm must both be (N, 2)")
    n = len(uv)
    if n < 4:
        raise ValueError(f"a homography needs >= 4 correspondences, got {n}")
    rng = np.random.default_rng(seed)
    best = np.zeros(n, dtype=bool)
    best_err = np.inf
    for _ in range(iterations if n > 4 else 1):
        idx = rng.choice(n, 4, replace=False) if n > 4 else np.arange(4)
        if _degenerate(uv[idx]) or _degenerate(xy[idx]):
            continue
        H = dlt_homography(uv[idx], xy[idx])
        if not np.all(np.isfinite(H)):
            continue
        with np.errstate(all="ignore"):
            e = _reproj_px(H, uv, xy)
        inl = e < ransac_threshold_px
        score = np.sum(np.minimum(e, ransac_threshold_px) ** 2)  # MSAC
        if inl.sum() > best.sum() or (inl.sum() == best.sum() and score < best_err):
            best, best_err = inl, score
    if best.sum() < 4:
        raise ValueError("no 4 correspondences agree on a homography (degenerate or all outliers)")
    H = dlt_homography(uv[best], xy[best])
    # Refit until the inlier set is stable (points that the refit explains join it).
    for _ in range(5):
        inl = _reproj_px(H, uv, xy) < ransac_threshold_px
        if inl.sum() < 4 or np.array_equal(inl, best):
            break
        best = inl
        H = dlt_homography(uv[best], xy[best])
    H = _polish(H, uv[best], xy[best])
    imap = ImageMap(H)
    e_px = _reproj_px(H, uv[best], xy[best])
    e_mm = np.linalg.norm(imap.to_plane(uv[best]) - xy[best], axis=1)
    report = {
        "n_points": int(n), "n_inliers": int(best.sum()),
        "outlier_indices": np.flatnonzero(~best).tolist(),
        "reprojection_rmse_px": float(np.sqrt(np.mean(e_px ** 2))),
        "reprojection_median_px": float(np.median(e_px)),
        "reprojection_max_px": float(e_px.max()),
        "plane_rmse_mm": float(np.sqrt(np.mean(e_mm ** 2))),
        "plane_max_mm": float(e_mm.max()),
        "mm_per_pixel": imap.mm_per_pixel(uv[best].mean(axis=0)),
        "ransac_threshold_px": float(ransac_threshold_px),
    }
    return imap, report


def _polish(H: np.ndarray, uv: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Minimise the pixel reprojection error over the 8 free entries (Levenberg-Marquardt)."""
    from scipy.optimize import least_squares

    if len(uv) < 5:
        return H

    def res(h: np.ndarray) -> np.ndarray:
        Hh = np.append(h, 1.0).reshape(3, 3)
        return (_apply(np.linalg.inv(Hh), xy) - uv).ravel()

    h0 = (H / H[2, 2]).ravel()[:8]
    out = least_squares(res, h0, method="lm")
    if not np.all(np.isfinite(out.x)) or out.cost > 0.5 * np.sum(res(h0) ** 2):
        return H
    return np.append(out.x, 1.0).reshape(3, 3)


def load_image_map(path: str | Path) -> ImageMap:
    """Read an ``image_map.json`` (schema IMAGE_MAP) written by ``ctendo calibrate image-map``."""
    from ctendo_cli.io.artifacts import IMAGE_MAP, finite_array, read_json

    doc = read_json(path, IMAGE_MAP)
    H = finite_array(path, "plane_from_image", doc["plane_from_image"], shape=(3, 3))
    if abs(np.linalg.det(H)) < 1e-15:
        raise CtendoError("plane_from_image is singular", path)
    return ImageMap(H)


def run_image_map_calibration(path: str | Path, doc: dict, *, config, seed: int = 0) -> dict:
    """The ``ctendo calibrate image-map`` stage on a read IMAGE_CORRESPONDENCES document.

    Returns the IMAGE_MAP payload: ``plane_from_image`` (3, 3), ``image_from_plane`` and
    the fit report.
    """
    from ctendo_cli.io.artifacts import finite_array

    uv = finite_array(path, "image_px", doc["image_px"], shape=(None, 2))
    xy = finite_array(path, "plane_mm", doc["plane_mm"], shape=(None, 2))
    if len(uv) != len(xy):
        raise CtendoError(f"image_px has {len(uv)} points but plane_mm has {len(xy)}", path)
    try:
        imap, report = fit_image_map(uv, xy, ransac_threshold_px=config.ransac_threshold_px,
                                     iterations=config.ransac_iterations, seed=seed)
    except ValueError as exc:
        raise CtendoError(str(exc), path) from None
    return {"plane_from_image": imap.plane_from_image.tolist(),
            "image_from_plane": np.linalg.inv(imap.plane_from_image).tolist(),
            "frame": "image (u, v) px -> plane gamma_p (x, y) mm", **report}
