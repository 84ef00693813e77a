"""Identification of the kinematic compensation terms theta_rz and K_c (paper eq. 4).

Per pose, the base-plate markers give the camera pose of the marker frame {O_E} (Kabsch
fit to their known layout), which expresses the measured tip and wrist-joint markers in
{O_E}. The model predicts both from the commanded joints ``q_e'``:
``q_e = q_e' (1 + k_c)`` and the roll ``R_z(theta_rz)`` between {O_E} and the flexible
section (:func:`ctendo_cli.kinematics.endoscope.tip_and_wrist`). The five terms minimise
a robust (``soft_l1`` by default) sum of the 3-D residuals of both markers, so poses
spoilt by hysteresis or a bad detection weigh less.

Reported: the terms, their standard errors (Gauss-Newton covariance scaled by a robust
residual variance), the condition number of the column-scaled Jacobian (identifiability),
and the RMSE of the tip and of the wrist joints before (identity terms) and after.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ctendo_cli.calibration.config import CalibrateConfig
from ctendo_cli.errors import CtendoError
from ctendo_cli.kinematics.endoscope import EndoGeometry, tip_and_wrist
from ctendo_cli.kinematics.system import N_ARM, N_ENDO, N_JOINTS, Compensation

PARAM_NAMES = ("theta_rz", "k_c1", "k_c2", "k_c3", "k_c4")


@dataclass
class CalibData:
    """Validated measurements (see :func:`validate_calib_data`)."""

    q_cmd: np.ndarray  # (M, 11) rad
    base_markers_camera: np.ndarray  # (M, K, 3) mm
    tip_marker_camera: np.ndarray  # (M, 3)
    wrist_marker_camera: np.ndarray  # (M, 3)
    base_markers_endo: np.ndarray  # (K, 3)
    noise_mm: float | None = None


@dataclass
class CalibrationResult:
    compensation: Compensation
    std_error: np.ndarray  # (5,) theta_rz rad, k_c
    condition_number: float
    rmse_tip_before_mm: float
    rmse_tip_after_mm: float
    rmse_wrist_before_mm: float
    rmse_wrist_after_mm: float
    n_poses: int
    residuals_after_mm: np.ndarray  # (M, 2): |tip|, |wrist| residual norms
    camera_from_endo: np.ndarray  # (4, 4): mean over poses
    converged: bool
    n_outliers: int
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        r = self.residuals_after_mm
        return {
            "theta_rz": self.compensation.theta_rz,
            "k_c": self.compensation.k_c.tolist(),
            "std_error": dict(zip(PARAM_NAMES, self.std_error.tolist())),
            "condition_number": self.condition_number,
            "rmse_tip_before_mm": self.rmse_tip_before_mm,
            "rmse_tip_after_mm": self.rmse_tip_after_mm,
            "rmse_wrist_before_mm": self.rmse_wrist_before_mm,
            "rmse_wrist_after_mm": self.rmse_wrist_after_mm,
            "n_poses": self.n_poses,
            "residual_stats_mm": {
                "tip_median": float(np.median(r[:, 0])), "tip_p95": float(np.percentile(r[:, 0], 95)),
                "tip_max": float(r[:, 0].max()), "wrist_median": float(np.median(r[:, 1])),
                "wrist_p95": float(np.percentile(r[:, 1], 95)), "wrist_max": float(r[:, 1].max()),
                "n_outliers": self.n_outliers,
            },
            "converged": self.converged,
            **self.extra,
        }


def validate_calib_data(path: str | Path, arrays: dict, meta: dict | None = None) -> CalibData:
    """Check shapes and finiteness of a CALIB_DATA file's arrays; CtendoError naming the field."""
    from ctendo_cli.io.artifacts import finite_array

    q = finite_array(path, "q_cmd", arrays["q_cmd"], shape=(None, N_JOINTS))
    M = len(q)
    layout = finite_array(path, "base_markers_endo", arrays["base_markers_endo"], shape=(None, 3))
    K = len(layout)
    if K < 3:
        raise CtendoError(f"base_markers_endo: need >= 3 base markers, got {K}", path)
    base = finite_array(path, "base_markers_camera", arrays["base_markers_camera"],
                        shape=(M, K, 3))
    tip = finite_array(path, "tip_marker_camera", arrays["tip_marker_camera"], shape=(M, 3))
    wrist = finite_array(path, "wrist_marker_camera", arrays["wrist_marker_camera"], shape=(M, 3))
    centred = layout - layout.mean(axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-3) < 2:
        raise CtendoError("base_markers_endo: the base markers are collinear (no frame)", path)
    noise = (meta or {}).get("noise_mm")
    return CalibData(q, base, tip, wrist, layout,
                     float(noise) if isinstance(noise, (int, float)) and noise > 0 else None)


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(4, 4) rigid ``dst_from_src`` minimising ``|dst - T src|^2`` over (K, 3) point pairs."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    H = (src - cs).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cd - R @ cs
    return T


def _markers_in_endo(data: CalibData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tip and wrist markers in {O_E} (M, 3) and the camera poses of {O_E} (M, 4, 4).

    With the arm held still (the paper's experiment) {O_E} does not move, so one Kabsch
    fit to every pose's plate markers gives its pose with sqrt(M) less noise; otherwise
    each pose gets its own fit.
    """
    M = len(data.q_cmd)
    arm_still = bool(np.all(np.ptp(data.q_cmd[:, :N_ARM], axis=0) < 1e-9))
    if arm_still:
        K = len(data.base_markers_endo)
        T = kabsch(np.tile(data.base_markers_endo, (M, 1)),
                   data.base_markers_camera.reshape(M * K, 3))
        cam_from_endo = np.broadcast_to(T, (M, 4, 4))
    else:
        cam_from_endo = np.stack([kabsch(data.base_markers_endo, data.base_markers_camera[m])
                                  for m in range(M)])
    R, t = cam_from_endo[:, :3, :3], cam_from_endo[:, :3, 3]
    tip = np.einsum("mji,mj->mi", R, data.tip_marker_camera - t)
    wrist = np.einsum("mji,mj->mi", R, data.wrist_marker_camera - t)
    return tip, wrist, np.asarray(cam_from_endo)


def _predict(geom: EndoGeometry, q_endo: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return tip_and_wrist(geom, q_endo * (1.0 + x[1:]), x[0])


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _mean_rigid(Ts: np.ndarray) -> np.ndarray:
    """Chordal mean of rigid transforms (M, 4, 4): SVD-projected mean rotation, mean translation."""
    U, _, Vt = np.linalg.svd(Ts[:, :3, :3].mean(axis=0))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = Ts[:, :3, 3].mean(axis=0)
    return T


def identify_compensation(data: CalibData, geom: EndoGeometry, *, config: CalibrateConfig,
                          path: str | Path | None = None) -> CalibrationResult:
    """Fit theta_rz and K_c to the measurements by robust nonlinear least squares.

    Raises
    ------
    CtendoError
        Too few poses, a joint that never moved, or an ill-conditioned (unidentifiable) fit.
    """
    from scipy.optimize import least_squares

    M = len(data.q_cmd)
    if M < config.min_poses:
        raise CtendoError(f"too few poses to identify 5 compensation terms: {M} "
                          f"(need >= {config.min_poses})", path)
    q_e = data.q_cmd[:, N_ARM:]
    still = [i + 1 for i in range(N_ENDO) if np.ptp(q_e[:, i]) < 1e-3]
    if still:
        raise CtendoError(f"too few poses to identify: endoscope joint(s) {still} never move, "
                          "so their K_c terms are unobservable", path)
    tip_m, wrist_m, cam_from_endo = _markers_in_endo(data)
    sigma = data.noise_mm or config.noise_mm

    def residual(x: np.ndarray) -> np.ndarray:
        tip, wrist = _predict(geom, q_e, x)
        return np.concatenate([(tip - tip_m).ravel(), (wrist - wrist_m).ravel()]) / sigma

    x0 = np.zeros(5)
    res = least_squares(residual, x0, loss=config.loss, f_scale=config.f_scale_sigma,
                        x_scale=np.array([0.05, 0.1, 0.1, 0.1, 0.1]), method="trf",
                        bounds=(np.array([-np.pi, -0.95, -0.95, -0.95, -0.95]),
                                np.array([np.pi, 5.0, 5.0, 5.0, 5.0])),
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    x = res.x
    # Plain (not loss-weighted) Jacobian at the solution, central differences.
    r0 = residual(x)
    J = np.empty((len(r0), 5))
    for i in range(5):
        d = np.zeros(5)
        d[i] = 1e-6
        J[:, i] = (residual(x + d) - residual(x - d)) / 2e-6
    col = np.linalg.norm(J, axis=0)
    if np.any(col < 1e-12):
        raise CtendoError("the data do not constrain every compensation term", path)
    sv = np.linalg.svd(J / col, compute_uv=False)
    cond = float(sv[0] / sv[-1])
    if not np.isfinite(cond) or cond > config.max_condition:
        raise CtendoError(f"compensation terms not identifiable from these poses (condition "
                          f"number {cond:.3g} > {config.max_condition:.3g})", path)
    # Robust residual scale (MAD) for the covariance, in units of sigma.
    s_rob = 1.4826 * np.median(np.abs(r0 - np.median(r0)))
    cov = np.linalg.inv(J.T @ J) * max(s_rob, 1e-12) ** 2
    std = np.sqrt(np.diag(cov))
    tip_b, wrist_b = _predict(geom, q_e, x0)
    tip_a, wrist_a = _predict(geom, q_e, x)
    res_norm = np.column_stack([np.linalg.norm(tip_a - tip_m, axis=1),
                                np.linalg.norm(wrist_a - wrist_m, axis=1)])
    comp = Compensation(float(x[0]), x[1:])
    return CalibrationResult(
        compensation=comp, std_error=std, condition_number=cond,
        rmse_tip_before_mm=_rmse(tip_b, tip_m), rmse_tip_after_mm=_rmse(tip_a, tip_m),
        rmse_wrist_before_mm=_rmse(wrist_b, wrist_m), rmse_wrist_after_mm=_rmse(wrist_a, wrist_m),
        n_poses=M, residuals_after_mm=res_norm, camera_from_endo=_mean_rigid(cam_from_endo),
        converged=bool(res.success), n_outliers=int(np.sum(np.abs(r0) > config.f_scale_sigma)),
        extra={"noise_mm_assumed": sigma, "loss": config.loss, "nfev": int(res.nfev)})


def noise_floor(data: CalibData, geom: EndoGeometry, compensation: Compensation) -> dict:
    """RMSE of tip and wrist under given terms (e.g. the simulation's truth), mm."""
    tip_m, wrist_m, _ = _markers_in_endo(data)
    x = np.concatenate([[compensation.theta_rz], compensation.k_c])
    tip, wrist = _predict(geom, data.q_cmd[:, N_ARM:], x)
    return {"rmse_tip_mm": _rmse(tip, tip_m), "rmse_wrist_mm": _rmse(wrist, wrist_m)}


def run_kinematic_calibration(path: str | Path, arrays: dict, meta: dict, *,
                              config: CalibrateConfig, robot_urdf: str | Path | None = None,
                              endoscope_config: str | Path | None = None
                              ) -> tuple[dict, list[str]]:
    """The whole ``ctendo calibrate`` stage on a read CALIB_DATA file.

    Returns the CALIBRATION payload and the before/after table (lines for stderr). With the
    arm held still, the payload also gives ``base_from_camera`` (the camera pose implied by
    the arm's forward kinematics and the base markers).
    """
    from ctendo_cli.kinematics.system import load_system

    data = validate_calib_data(path, arrays, meta)
    system = load_system(robot_urdf=robot_urdf, endoscope_config=endoscope_config)
    result = identify_compensation(data, system.geometry, config=config, path=path)
    payload = result.summary()
    payload["frame"] = "endo (marker frame {O_E}); camera measurements"
    payload["units"] = "mm, rad"
    payload["endoscope"] = system.endoscope.model_dump()
    if np.all(np.ptp(data.q_cmd[:, :N_ARM], axis=0) < 1e-9):
        from ctendo_cli import frames

        base_from_camera = system.base_from_endo(data.q_cmd[0]) @ frames.invert(
            result.camera_from_endo)
        payload["base_from_camera"] = base_from_camera.tolist()
    truth = meta.get("true_compensation") if isinstance(meta, dict) else None
    if isinstance(truth, dict) and {"theta_rz", "k_c"} <= truth.keys():
        true_comp = Compensation(float(truth["theta_rz"]), np.asarray(truth["k_c"], dtype=float))
        payload["simulation_check"] = {
            "true_theta_rz": true_comp.theta_rz, "true_k_c": true_comp.k_c.tolist(),
            "theta_rz_error": result.compensation.theta_rz - true_comp.theta_rz,
            "k_c_error": (result.compensation.k_c - true_comp.k_c).tolist(),
            "rmse_with_true_terms_mm": noise_floor(data, system.geometry, true_comp),
        }
    k, sd = result.compensation.k_c, result.std_error
    table = [
        f"calibration: {result.n_poses} poses, loss {config.loss}, condition number "
        f"{result.condition_number:.3g}, converged {result.converged}",
        f"  theta_rz = {result.compensation.theta_rz:.5f} +- {sd[0]:.5f} rad",
        "  K_c diag = " + ", ".join(f"{v:.4f}" for v in k),
        "   std err = " + ", ".join(f"{v:.4f}" for v in sd[1:]),
        "                 before     after   (RMSE, mm)",
        f"  tip         {result.rmse_tip_before_mm:9.3f} {result.rmse_tip_after_mm:9.3f}",
        f"  wrist joint {result.rmse_wrist_before_mm:9.3f} {result.rmse_wrist_after_mm:9.3f}",
        "  (paper after calibration: tip 1.11 mm, wrist joints 0.32 mm)",
    ]
    if "simulation_check" in payload:
        fl = payload["simulation_check"]["rmse_with_true_terms_mm"]
        table.append(f"  with the true terms: tip {fl['rmse_tip_mm']:.3f}, "
                     f"wrist {fl['rmse_wrist_mm']:.3f} (noise + hysteresis floor)")
    return payload, table
