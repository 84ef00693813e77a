"""Predicted registration errors: TRE (Fitzpatrick-West-Maurer), FRE, FLE from residuals.

Conventions. FLE is the RMS length of the 3-D localisation error of one marker,
``FLE^2 = E|e|^2`` (for isotropic Gaussian noise of standard deviation sigma per axis,
``FLE = sqrt(3) sigma``). TRE and FRE are RMS lengths in the same sense. All mm.

For N markers with equal, isotropic, independent FLE (Fitzpatrick, West & Maurer 1998,
IEEE TMI 17(5)):

    E[TRE^2(r)] ~= FLE^2 / N * (1 + 1/3 sum_k d_k^2 / f_k^2)        (first order)
    E[FRE^2]    ~= (1 - 2/N) FLE^2          (FRE^2 = mean of squared residuals)

with d_k the distance of the target r from principal axis k of the marker set and f_k the
RMS distance of the markers from that axis. :func:`tre_covariance` gives the full (3, 3)
covariance of the target error to the same first order, for any weights and per-marker FLE;
with equal weights and FLE its trace is the FWM expression (tested).
"""

from __future__ import annotations

import numpy as np


def fwm_tre_sq(body_pts: np.ndarray, targets: np.ndarray, fle_mm: float) -> np.ndarray:
    """FWM expected squared TRE (mm^2) at targets (M, 3), markers (N, 3), both in the body frame."""
    P = np.asarray(body_pts, dtype=float)
    r = np.atleast_2d(np.asarray(targets, dtype=float))
    c = P.mean(axis=0)
    X = P - c
    # Principal axes of the marker set; f_k^2 = mean squared distance of markers from axis k.
    _, _, Vt = np.linalg.svd(X, full_matrices=False)
    proj = X @ Vt.T  # (N, 3) coordinates along the axes
    sq = proj ** 2
    f_sq = np.array([np.mean(sq.sum(axis=1) - sq[:, k]) for k in range(3)])
    rp = (r - c) @ Vt.T
    rsq = rp ** 2
    d_sq = np.stack([rsq.sum(axis=1) - rsq[:, k] for k in range(3)], axis=1)  # (M, 3)
    return fle_mm ** 2 / len(P) * (1.0 + np.sum(d_sq / f_sq, axis=1) / 3.0)


def tre_covariance(body_pts: np.ndarray, targets: np.ndarray, fle_mm: np.ndarray | float, *,
                   weights: np.ndarray | None = None) -> np.ndarray:
    """First-order covariance (M, 3, 3), mm^2, of the mapped target error, body frame.

    Linearises the weighted least-squares fit ``min sum w_i |R p_i + t - q_i|^2`` about the
    truth: with noise ``e_i`` on the measured markers (isotropic, ``E|e_i|^2 = fle_i^2``),
    the pose error ``xi = (omega, tau)`` is ``(J^T W J)^-1 J^T W e`` with ``J_i = [-skew(p_i), I]``
    and the target error ``omega x r + tau``. Frame: the body's (rotate by the registered
    rotation to express it in the reference frame; the trace is frame independent).

    Parameters
    ----------
    body_pts : (N, 3)
    targets : (M, 3)
        Target points in the body frame, mm.
    fle_mm : float or (N,)
        Per-marker FLE (RMS 3-D length), mm.
    weights : (N,), optional
        The weights the registration used.
    """
    P = np.asarray(body_pts, dtype=float)
    r = np.atleast_2d(np.asarray(targets, dtype=float))
    n = len(P)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    var = np.broadcast_to(np.asarray(fle_mm, dtype=float) ** 2 / 3.0, (n,))  # per axis
    c = (w @ P) / w.sum()  # linearise about the weighted centroid (any origin gives the same)
    A = _normal_matrix(P - c, w)
    Ainv = np.linalg.inv(A)
    cov_xi = Ainv @ _normal_matrix(P - c, w ** 2 * var) @ Ainv  # (6, 6), omega then tau
    S = _skew_stack(r - c)  # d(target)/d(omega) = -skew(x), d/d(tau) = I
    C_ww, C_wt, C_tt = cov_xi[:3, :3], cov_xi[:3, 3:], cov_xi[3:, 3:]
    SC = np.einsum("mij,jk->mik", S, C_wt)
    return (np.einsum("mij,jk,mlk->mil", S, C_ww, S) - SC - np.swapaxes(SC, 1, 2) + C_tt)


def _skew_stack(v: np.ndarray) -> np.ndarray:
    """(M, 3, 3) cross-product matrices of (M, 3) vectors."""
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    return S - np.swapaxes(S, 1, 2)


def _normal_matrix(p: np.ndarray, a: np.ndarray) -> np.ndarray:
    """sum_i a_i J_i^T J_i (6, 6) for J_i = [-skew(p_i), I], points (N, 3), coefficients (N,)."""
    S = _skew_stack(p)
    M = np.zeros((6, 6))
    M[:3, :3] = np.einsum("n,nji,njk->ik", a, S, S)  # sum a S^T S
    M[:3, 3:] = np.einsum("n,nij->ij", a, S)  # sum a (-S)^T = sum a S
    M[3:, :3] = M[:3, 3:].T
    M[3:, 3:] = np.eye(3) * a.sum()
    return M


def expected_fre_rms_mm(n_markers: int, fle_mm: float) -> float:
    """sqrt(E[FRE^2]) for n markers of equal FLE: ``sqrt(1 - 2/N) FLE`` (3N - 6 degrees of freedom)."""
    return float(np.sqrt(max(0.0, 1.0 - 2.0 / n_markers)) * fle_mm)


def estimate_fle_mm(residuals_mm: list[np.ndarray]) -> tuple[float, int]:
    """FLE (mm) from the residuals of several independent registrations, pooled.

    Unbiased in FLE^2 to first order: ``FLE^2 = sum |r|^2 / sum (N_b - 2)`` (each body of
    ``N_b`` markers leaves ``3 N_b - 6`` degrees of freedom out of ``3 N_b`` per-axis
    residual components). Returns the estimate and the number of degrees of freedom.
    """
    ss = sum(float(np.sum(np.asarray(r) ** 2)) for r in residuals_mm)
    dof = sum(3 * len(r) - 6 for r in residuals_mm)
    if dof <= 0:
        return float("nan"), 0
    return float(np.sqrt(3.0 * ss / dof)), dof


def expected_norm_mm(cov: np.ndarray) -> float:
    """E|x| (mm) for x ~ N(0, cov), cov (3, 3), exactly (a 1-D integral, no sampling).

    Uses ``sqrt(q) = 1/(2 sqrt(pi)) int_0^inf (1 - exp(-t q)) t^(-3/2) dt`` and the Gaussian's
    moment generating function ``E exp(-t x^T x) = prod_k (1 + 2 t lambda_k)^(-1/2)``.
    The FWM formula predicts the RMS ``sqrt(E|x|^2) = sqrt(trace cov)``; the mean length is
    smaller (by ``sqrt(8 / (3 pi)) = 0.921`` for isotropic errors), so compare Monte-Carlo
    means with this and Monte-Carlo RMS with the FWM value.
    """
    from scipy.integrate import quad

    lam = np.clip(np.linalg.eigvalsh(np.asarray(cov, dtype=float)), 0.0, None)
    if lam.max() <= 0.0:
        return 0.0
    scale = float(lam.sum())
    lam = lam / scale  # integrate in units of the RMS, then scale back

    def integrand(u: float) -> float:  # t = u^2: smooth at 0, ~1/u^2 at infinity
        t = u * u
        if t < 1e-8:  # (1 - E exp(-tQ)) / t -> E Q = sum(lam) = 1
            return 2.0
        return 2.0 * (1.0 - float(np.prod(1.0 + 2.0 * t * lam) ** -0.5)) / t

    val, _ = quad(integrand, 0.0, np.inf, limit=200, epsabs=1e-12, epsrel=1e-10)
    return float(val / (2.0 * np.sqrt(np.pi)) * np.sqrt(scale))
