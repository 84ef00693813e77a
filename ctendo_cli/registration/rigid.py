"""Point-set rigid registration (Umeyama / Kabsch), residuals and leave-one-out outlier rejection.

All points are ``(N, 3)`` float64 in mm. A registration of one marker body estimates
``ref_from_body``: the rigid transform that maps the markers' known coordinates in the body's
own frame (``body_mm``) onto their measured positions in the reference frame (the stereo
camera's): ``measured_i ~ ref_from_body @ body_i``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ctendo_cli import frames
from ctendo_cli.registration.tre import expected_fre_rms_mm, tre_covariance


@dataclass(frozen=True)
class RigidFit:
    """Result of :func:`fit_rigid`.

    Attributes
    ----------
    ref_from_body : (4, 4)
        Least-squares rigid transform, ``measured ~ apply(ref_from_body, body)``.
    residuals_mm : (N,)
        ``|apply(ref_from_body, body_i) - measured_i|`` per marker, mm.
    """

    ref_from_body: np.ndarray
    residuals_mm: np.ndarray

    @property
    def fre_rms_mm(self) -> float:
        """Fiducial registration error: RMS of the residuals, mm."""
        return float(np.sqrt(np.mean(self.residuals_mm ** 2)))


def fit_rigid(body_pts: np.ndarray, measured_pts: np.ndarray, *,
              weights: np.ndarray | None = None) -> RigidFit:
    """Weighted least-squares rigid transform between corresponding point sets (Umeyama 1991).

    Minimises ``sum_i w_i |R body_i + t - measured_i|^2`` over rotations R (det +1) and t.
    The SVD of the weighted cross-covariance gives R; the reflection guard flips the sign of
    the smallest singular direction when the unconstrained optimum would be a reflection
    (noisy, nearly planar marker sets), so the result is always a proper rotation.

    Parameters
    ----------
    body_pts : (N, 3)
        Marker coordinates in the body frame, mm.
    measured_pts : (N, 3)
        The same markers measured in the reference frame, mm.
    weights : (N,), optional
        Non-negative weights (e.g. inverse variances); default all 1.

    Returns
    -------
    RigidFit
        ``ref_from_body`` and the per-marker residuals.

    Raises
    ------
    ValueError
        Fewer than 3 points, mismatched shapes or non-positive total weight. Geometry checks
        with user-facing messages are in :func:`check_marker_geometry`.
    """
    P = np.asarray(body_pts, dtype=float)
    Q = np.asarray(measured_pts, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise ValueError(f"expected two (N, 3) arrays of equal shape, got {P.shape} and {Q.shape}")
    if len(P) < 3:
        raise ValueError("a rigid registration needs at least 3 points")
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if w.shape != (len(P),) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError("weights must be (N,) non-negative with a positive sum")
    w = w / w.sum()
    p0 = w @ P
    q0 = w @ Q
    H = (P - p0).T @ ((Q - q0) * w[:, None])  # sum_i w_i (p_i - p0)(q_i - q0)^T
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    if d == 0:
        d = 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    t = q0 - R @ p0
    T = frames.make_transform(R, t)
    res = np.linalg.norm(frames.apply(T, P) - Q, axis=1)
    return RigidFit(T, res)


def line_rms_mm(points: np.ndarray) -> float:
    """RMS distance (mm) of points (N, 3) from their best-fit line (0 when collinear)."""
    P = np.asarray(points, dtype=float)
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return float(np.sqrt(np.sum(s[1:] ** 2) / len(P)))


def check_marker_geometry(body_pts: np.ndarray, *, collinear_tol_mm: float) -> str | None:
    """Why this marker layout cannot fix a rigid pose, or ``None`` when it can.

    Parameters
    ----------
    body_pts : (N, 3)
        Marker coordinates in the body frame, mm.
    collinear_tol_mm
        Layouts whose RMS distance from their best-fit line is below this are refused: the
        rotation about that line would be undetermined (or dominated by noise).
    """
    P = np.asarray(body_pts, dtype=float)
    if len(P) < 3:
        return f"needs at least 3 markers, has {len(P)}"
    d = line_rms_mm(P)
    if d < collinear_tol_mm:
        return (f"markers are collinear (RMS distance from their common line {d:.3g} mm < "
                f"{collinear_tol_mm:g} mm): the rotation about that line is undetermined")
    return None


@dataclass(frozen=True)
class Rejection:
    """One marker dropped by :func:`fit_rigid_robust`."""

    index: int
    loo_residual_mm: float  # distance of the marker from where the others put it
    threshold_mm: float  # what it had to exceed
    fre_before_mm: float  # FRE (RMS) of all kept markers before the drop
    fre_after_mm: float  # FRE (RMS) of the others
    ambiguous: bool  # another single drop explained the data about as well


@dataclass(frozen=True)
class RobustFit:
    """Result of :func:`fit_rigid_robust`: the final fit on the kept markers."""

    fit: RigidFit
    kept: np.ndarray  # (K,) indices into the input markers
    rejected: list[Rejection] = field(default_factory=list)


def fit_rigid_robust(body_pts: np.ndarray, measured_pts: np.ndarray, *,
                     threshold_mm: float, collinear_tol_mm: float,
                     fle_mm: float | np.ndarray | None = None, fle_factor: float = 5.0,
                     weights: np.ndarray | None = None, max_drops: int | None = None,
                     ambiguity_ratio: float = 2.0) -> RobustFit:
    """Rigid fit with leave-one-out rejection of displaced markers.

    Each round fits the kept markers without each one in turn. The candidate is the marker
    whose removal leaves the most rigid set (smallest FRE of the others); it is dropped when
    its leave-one-out residual (its distance from where the other markers' fit puts it)
    exceeds the threshold: ``threshold_mm``, or, when ``fle_mm`` is given, the larger of that
    and ``fle_factor`` times the residual's predicted RMS ``sqrt(FLE^2 + TRE_others^2)`` (the
    others' fit extrapolates to the left-out marker, so its TRE there counts). Rounds repeat
    while at least 4 markers remain, the remaining set stays non-collinear and ``max_drops``
    is not reached.

    With only 4 markers a single displaced marker cannot always be told apart: when it moves
    normal to the plane of itself and two others, dropping the fourth explains the data too.
    Such drops are flagged ``ambiguous``: the runner-up drop also leaves a set about as rigid
    (its FRE within ``ambiguity_ratio`` of the chosen one's, or below 3x the FRE that noise
    alone gives when ``fle_mm`` is known) and also exceeds its threshold. 5 or more
    non-coplanar markers resolve it.

    Parameters
    ----------
    body_pts, measured_pts : (N, 3)
        Corresponding markers, body frame and reference frame, mm.
    threshold_mm
        Leave-one-out residual above which a marker is an outlier, mm (the floor).
    fle_mm : float or (N,), optional
        FLE of the measured positions (RMS 3-D), for the noise-scaled threshold.
    fle_factor
        Multiple of the predicted leave-one-out RMS that counts as an outlier.
    collinear_tol_mm
        See :func:`check_marker_geometry`; a drop that would leave a collinear set is not made.
    weights : (N,), optional
        Per-marker weights passed to :func:`fit_rigid`.
    max_drops
        At most this many markers are dropped (default: as many as the rules allow).
    ambiguity_ratio
        Runner-up FRE / chosen FRE below which a drop is flagged ambiguous.
    """
    P = np.asarray(body_pts, dtype=float)
    Q = np.asarray(measured_pts, dtype=float)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=float)
    fle = None if fle_mm is None else np.broadcast_to(np.asarray(fle_mm, dtype=float), (len(P),))
    kept = np.arange(len(P))
    rejected: list[Rejection] = []
    limit = len(P) if max_drops is None else int(max_drops)
    fit = fit_rigid(P, Q, weights=w)

    def threshold(others: np.ndarray, i: int) -> float:
        if fle is None:
            return threshold_mm
        tre_sq = np.trace(tre_covariance(P[others], P[i], fle[others], weights=w[others])[0])
        return max(threshold_mm, fle_factor * float(np.sqrt(fle[i] ** 2 + tre_sq)))

    while len(kept) >= 4 and len(rejected) < limit:
        fre_all = fit.fre_rms_mm
        scores = []  # (fre of the others, loo residual, position in kept)
        for j in range(len(kept)):
            others = np.delete(kept, j)
            f = fit_rigid(P[others], Q[others], weights=w[others])
            i = kept[j]
            loo = float(np.linalg.norm(frames.apply(f.ref_from_body, P[i]) - Q[i]))
            scores.append((f.fre_rms_mm, loo, j))
        scores.sort()
        # The most rigid remainder that is not collinear (checked lazily: it rarely matters).
        best = next((c for c in scores
                     if line_rms_mm(P[np.delete(kept, c[2])]) >= collinear_tol_mm), None)
        if best is None:
            break
        fre_rest, loo, j = best
        thr = threshold(np.delete(kept, j), int(kept[j]))
        if loo <= thr:
            break
        rest = [c for c in scores if c[2] != j]
        ambiguous = False
        if rest:
            fre2, loo2, j2 = rest[0]
            others2 = np.delete(kept, j2)
            consistent = ambiguity_ratio * max(fre_rest, 1e-12)
            if fle is not None:  # or simply as rigid as noise allows
                fle2 = float(np.sqrt(np.mean(fle[others2] ** 2)))
                consistent = max(consistent, 3.0 * expected_fre_rms_mm(len(others2), fle2))
            ambiguous = bool(fre2 < consistent and loo2 > threshold(others2, int(kept[j2])))
        i = int(kept[j])
        kept = np.delete(kept, j)
        fit = fit_rigid(P[kept], Q[kept], weights=w[kept])
        rejected.append(Rejection(i, loo, thr, fre_all, fit.fre_rms_mm, ambiguous))
    return RobustFit(fit, kept, rejected)


def transform_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Rotation (rad) and translation (mm) difference of two rigid (4, 4) transforms.

    The angle is ``2 asin(|R_a^T R_b - I|_F / sqrt(8))``, accurate to machine precision for tiny
    angles (``arccos`` of the trace loses half the digits there).
    """
    Ra, Rb = np.asarray(a)[:3, :3], np.asarray(b)[:3, :3]
    dR = Ra.T @ Rb - np.eye(3)
    angle = 2.0 * np.arcsin(min(1.0, np.linalg.norm(dR) / np.sqrt(8.0)))
    return float(angle), float(np.linalg.norm(np.asarray(a)[:3, 3] - np.asarray(b)[:3, 3]))
