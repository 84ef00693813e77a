"""One ``run-control`` session as pure steps: prepare the pieces, run the loop, summarise.

:func:`prepare_run` builds the controller, supervisor, waypoint tracker and perception from
the planned path, the cavity's SDF, the registered phantom pose and the controller's
kinematic model, and finds the start configuration. :func:`ctendo_cli.control.loop.run_loop`
then runs it against any plant and imager, and :func:`summarise_run` turns the log into the
``run.npz`` arrays and the ``run.json`` summary.

Start configuration: the tip ``start_offset_mm`` before the path start (the nostril), on
the path's initial tangent, the tip axis along that tangent, endoscope joints zero (a
straight scope), from :func:`~ctendo_cli.kinematics.system.solve_ik` seeded with the
bench's measuring pose.

Body points: ``n_body_points`` from the tip back over the path length + 30 mm (all of the
scope that can be inside the nose); a point gets a distance constraint only when it is past
the entry plane (the nostril, normal to the initial tangent). In front of it the scope is
in the air outside the face, where the cavity's SDF is negative and there is no wall.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ctendo_cli import frames
from ctendo_cli.control.config import ControlConfig
from ctendo_cli.control.controller import Entry, QpController, speed_polytope
from ctendo_cli.segmentation.sdf import SdfInBase
from ctendo_cli.control.loop import LoopResult
from ctendo_cli.control.perception import TipPerception
from ctendo_cli.control.status import STATUS_NAMES, Status
from ctendo_cli.control.supervisor import Supervisor
from ctendo_cli.control.tracking import WaypointTracker, start_pose

PAPER = {"time_to_target_s": 81.0, "waypoint_rmse_mm": 1.48, "image_time_s": 1.16}


def path_in_base(waypoints_plane: np.ndarray, base_from_phantom: np.ndarray) -> np.ndarray:
    """Waypoints (N, 2) on gamma_p (phantom frame, z = 0) -> (N, 3) base frame, mm."""
    xy = np.asarray(waypoints_plane, dtype=float)
    return frames.apply(base_from_phantom, np.column_stack([xy, np.zeros(len(xy))]))


@dataclass
class PreparedRun:
    """Everything the loop needs, built for one run."""

    controller: QpController
    supervisor: Supervisor
    tracker: WaypointTracker
    perception: TipPerception | None
    q0: np.ndarray
    path_base_est: np.ndarray
    entry: Entry
    s_from_tip_mm: np.ndarray
    config: ControlConfig
    feedback: str
    calibrated: bool
    info: dict = field(default_factory=dict)


def prepare_run(*, waypoints_plane: np.ndarray, ct_from_phantom: np.ndarray, sdf,
                base_from_phantom_est: np.ndarray, model, d_o_mm: float, config: ControlConfig,
                feedback: str = "image", image_map=None, calibrated: bool = True,
                q_init: np.ndarray, detect=None, detect_method: str | None = None) -> PreparedRun:
    """Build the controller pieces and the start configuration for one run.

    Parameters
    ----------
    waypoints_plane : (N, 2)
        Planned path on gamma_p, mm (``path.json``).
    ct_from_phantom : (4, 4)
        ``ct_from_plane`` of ``path.json``.
    sdf
        Cavity :class:`~ctendo_cli.segmentation.sdf.SignedDistanceField` (CT-LPS).
    base_from_phantom_est : (4, 4)
        Registered phantom pose (``frames.json``).
    model
        The controller's ``ScopeSystem`` (calibrated or not).
    d_o_mm
        Obstacle distance tolerance.
    feedback
        ``"image"`` or ``"kinematic"``.
    image_map
        ``ImageMap`` (required for image feedback).
    q_init : (11,)
        Seed of the start IK (the bench's measuring pose).
    detect
        Tip detector override (tests); default ``vision.detector.detect_tip``.

    Raises
    ------
    CtendoError
        When the start pose cannot be reached (from ``solve_ik``).
    """
    from ctendo_cli.kinematics.system import solve_ik

    if feedback == "image" and image_map is None:
        raise ValueError("image feedback needs an image map")
    path_base = path_in_base(waypoints_plane, base_from_phantom_est)
    length = float(np.sum(np.linalg.norm(np.diff(path_base, axis=0), axis=1)))
    p_start, t_start = start_pose(path_base, config.tracking.start_offset_mm)
    q0 = solve_ik(model, p_start, t_start, q_init, endo_q=np.zeros(4))
    span = config.qp.body_span_mm if config.qp.body_span_mm is not None else length + 30.0
    span = min(span, float(model.scope_length_mm))
    s_body = np.linspace(0.0, span, config.qp.n_body_points)
    field_base = SdfInBase(sdf, np.asarray(ct_from_phantom) @ frames.invert(base_from_phantom_est))
    entry = Entry(path_base[0].copy(), t_start)
    controller = QpController(model, field_base, entry, config=config.qp, d_o_mm=d_o_mm,
                              s_from_tip_mm=s_body, path_base=path_base)
    nominal_age = config.sim.latency_s + 1.5 / config.sim.fps
    supervisor = Supervisor(lambda q: model.tip_position_jacobian(q)[0], base_from_phantom_est,
                            config=config.supervisor, feedback=feedback,
                            nominal_age_s=nominal_age, n_joints=model.n, dt_s=controller.dt_s)
    _, r = speed_polytope()
    tracker = WaypointTracker(path_base, config=config.tracking,
                              v_max_mm_s=config.qp.v_max_mm_s / r)
    perception = (TipPerception(image_map, method=detect_method, detect=detect)
                  if feedback == "image" else None)
    return PreparedRun(controller, supervisor, tracker, perception, q0, path_base, entry, s_body,
                       config, feedback, calibrated,
                       {"path_length_mm": length, "body_span_mm": span,
                        "start_base": p_start, "start_direction_base": t_start})


def _closest_approach(points: np.ndarray, track: np.ndarray) -> np.ndarray:
    """(N,) distance of each of ``points`` (N, 3) to the nearest sample of ``track`` (T, 3)."""
    good = np.all(np.isfinite(track), axis=1)
    tr = track[good]
    out = np.empty(len(points))
    for i in range(0, len(points), 64):
        d = np.linalg.norm(points[i:i + 64, None, :] - tr[None], axis=2)
        out[i:i + 64] = d.min(axis=1)
    return out


def distance_to_polyline(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) distance of points (N, 3) to the polyline (S, 3)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    out = np.empty(len(p))
    for i in range(0, len(p), 256):
        q = p[i:i + 256]
        t = np.clip(np.einsum("nsk,sk->ns", q[:, None, :] - a[None], ab) / L2, 0, 1)
        proj = a[None] + t[..., None] * ab[None]
        out[i:i + 256] = np.min(np.linalg.norm(q[:, None, :] - proj, axis=2), axis=1)
    return out


def _stats(x: np.ndarray) -> dict | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x) & (x > 0)]
    if x.size == 0:
        return None
    return {"median_ms": float(np.median(x) * 1e3), "p99_ms": float(np.percentile(x, 99) * 1e3),
            "max_ms": float(np.max(x) * 1e3), "n": int(x.size)}


def summarise_run(prep: PreparedRun, result: LoopResult, *, base_from_phantom_true: np.ndarray,
                  waypoints_plane: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                  qd_max: np.ndarray, d_o_mm: float, faults_injected: dict | None = None,
                  plant: str = "sim", success_tol_mm: float = 1.0,
                  render_times_s: list | None = None) -> tuple[dict, dict, dict]:
    """The ``run.npz`` arrays + meta and the ``run.json`` payload of a finished run.

    Success: the loop reached the target (``reached``) and the TRUE tip ended within
    ``success_tol_mm`` of it (when the plant knows the truth; else the estimate). The
    waypoint RMSE is over the planned waypoints, each scored by the closest approach of the
    true tip trajectory (the paper's seven-waypoint error, on every waypoint); the path RMSE
    is over the tip samples past the nostril, each to the nearest point of the path.
    """
    log = result.log
    a = log.arrays()
    T = len(a["t_s"])
    path_true = path_in_base(waypoints_plane, base_from_phantom_true)
    tip_true = a["tip_true_base"]
    has_truth = bool(np.any(np.all(np.isfinite(tip_true), axis=1)))
    tip_eval = tip_true if has_truth else a["tip_estimate_base"]
    target_true = path_true[-1] if has_truth else prep.path_base_est[-1]
    final_err = float(np.linalg.norm(tip_eval[-1] - target_true)) if T else float("nan")
    wp_err = _closest_approach(path_true if has_truth else prep.path_base_est, tip_eval)
    past = (tip_eval - prep.entry.point_base) @ prep.entry.direction_base > 0
    path_err = distance_to_polyline(tip_eval[past & np.all(np.isfinite(tip_eval), 1)],
                                 path_true if has_truth else prep.path_base_est)
    clear = a["min_clearance_mm"]
    viol_clear = int(np.sum(np.isfinite(clear) & (clear < d_o_mm)))
    q_check = a["q_true"] if np.all(np.isfinite(a["q_true"])) else a["q"]
    lim_viol = int(np.sum(np.any((q_check < q_min - 1e-9) | (q_check > q_max + 1e-9), axis=1)))
    vel_viol = int(np.sum(np.any(np.abs(a["q_dot"]) > qd_max + 1e-9, axis=1)))
    if T > 1:
        dq = np.diff(a["q"], axis=0) / np.maximum(np.diff(a["t_s"])[:, None], 1e-12)
        meas_vel_viol = int(np.sum(np.any(np.abs(dq) > qd_max * 1.001 + 1e-9, axis=1)))
    else:
        meas_vel_viol = 0
    success = bool(result.reached and final_err <= success_tol_mm)
    codes, counts = np.unique(a["status"], return_counts=True)
    sup = prep.supervisor
    meas = np.all(np.isfinite(a["tip_measured_base"]), axis=1) & np.all(np.isfinite(tip_true), 1)
    loc = np.linalg.norm(frames.apply(frames.invert(prep.supervisor.base_from_phantom),
                                      a["tip_measured_base"][meas])
                         - frames.apply(frames.invert(base_from_phantom_true), tip_true[meas]),
                         axis=1)
    # The estimate lives in the registered frames: compare it with the truth in the phantom
    # frame (each through its own phantom pose), where the controller's errors cancel.
    if has_truth:
        est_ph = frames.apply(frames.invert(prep.supervisor.base_from_phantom),
                              a["tip_estimate_base"])
        true_ph = frames.apply(frames.invert(base_from_phantom_true), tip_true)
        est_err = np.linalg.norm(est_ph - true_ph, axis=1)
    else:
        est_err = None
    faults_injected = faults_injected or {}
    faults = [f"{k}: {v}" for k, v in faults_injected.items() if v]
    summary = {
        "success": success,
        "reached": bool(result.reached),
        "final_status": STATUS_NAMES[int(result.final_status)],
        "message": result.message,
        "time_to_target_s": result.time_to_target_s,
        "paper": PAPER,
        "duration_s": float(a["t_s"][-1] - a["t_s"][0]) if T else 0.0,
        "ticks": T,
        "wall_time_s": result.wall_time_s,
        "final_error_mm": final_err,
        "waypoint_rmse_mm": float(np.sqrt(np.mean(wp_err ** 2))),
        "waypoint_max_mm": float(np.max(wp_err)),
        "path_rmse_mm": float(np.sqrt(np.mean(path_err ** 2))) if path_err.size else None,
        "min_clearance_mm": float(np.nanmin(clear)) if np.any(np.isfinite(clear)) else None,
        "min_model_clearance_mm": (float(np.nanmin(a["model_clearance_mm"]))
                                   if np.any(np.isfinite(a["model_clearance_mm"])) else None),
        "d_o_mm": float(d_o_mm),
        "clearance_violation_ticks": viol_clear,
        "joint_limit_violation_ticks": lim_viol,
        "velocity_limit_violation_ticks": vel_viol,
        "measured_velocity_violation_ticks": meas_vel_viol,
        "tip_estimate_rmse_phantom_mm": (float(np.sqrt(np.nanmean(est_err ** 2)))
                                 if est_err is not None else None),
        "faults": faults,
        "faults_injected": faults_injected,
        "events": result.events,
        "detection": {**sup.counts,
                      "method": prep.perception.method if prep.perception is not None else None,
                      "localisation_rmse_phantom_mm": float(np.sqrt(np.mean(loc ** 2))) if loc.size else None,
                      "detect_time": (_stats(np.asarray(prep.perception.detect_times_s))
                                      if prep.perception is not None else None),
                      "render_time": _stats(np.asarray(render_times_s or [])),
                      "roi_fallbacks": (prep.perception.roi_used
                                        if prep.perception is not None else 0)},
        "stuck_joints": np.flatnonzero(sup.stuck).tolist(),
        "tick_time": _stats(a["tick_time_s"]),
        "solve_time": _stats(a["solve_time_s"]),
        "solver": prep.config.qp.solver,
        "feedback": prep.feedback,
        "calibrated": prep.calibrated,
        "plant": plant,
        "status_names": {str(k): v for k, v in STATUS_NAMES.items()},
        "status_counts": {STATUS_NAMES[int(c)]: int(n) for c, n in zip(codes, counts)},
        "path_length_mm": prep.info["path_length_mm"],
        "body_span_mm": prep.info["body_span_mm"],
        "n_body_points": int(len(prep.s_from_tip_mm)),
    }
    arrays = {
        "t_s": a["t_s"], "q": a["q"], "q_dot": a["q_dot"], "q_true": a["q_true"],
        "tip_true_base": tip_true, "tip_measured_base": a["tip_measured_base"],
        "tip_estimate_base": a["tip_estimate_base"], "target_base": a["target_base"],
        "min_clearance_mm": clear, "model_clearance_mm": a["model_clearance_mm"],
        "solve_time_s": np.where(a["solve_time_s"] > 0, a["solve_time_s"], np.nan),
        "tick_time_s": np.where(a["tick_time_s"] > 0, a["tick_time_s"], np.nan),
        "status": a["status"], "waypoint_index": a["waypoint_index"],
        "image_time_s": a["image_time_s"], "image_acquired_s": a["image_acquired_s"],
        "slack_mm_s": a["slack_mm_s"],
        "path_base": prep.path_base_est, "path_true_base": path_true,
        "base_from_phantom_true": np.asarray(base_from_phantom_true, float),
        "base_from_phantom_est": np.asarray(prep.supervisor.base_from_phantom, float),
        "s_from_tip_mm": prep.s_from_tip_mm, "q0": prep.q0,
    }
    meta = {"frame": "base", "units": "mm, rad, s", "status_names": STATUS_NAMES,
            "tip_measured": "image tip on gamma_p (x, y via K) with the model's out-of-plane "
                            "coordinate, base frame; NaN where no frame was fused",
            "min_clearance_mm": "true clearance (cavity SDF in the true bench pose minus the "
                                "scope radius) of the inserted body points; model clearance "
                                "where the plant has no truth",
            "image_time_s": "detection time of the frame handled at that tick (NaN: none)"}
    return arrays, meta, summary


def status_of(code: int) -> str:
    return Status(code).name.lower()
