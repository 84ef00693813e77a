"""Metrics of closed-loop trials against the planned path (the paper's Experiments section).

Definitions (also written into report.md):

- **Selected waypoints**: ``n`` points equally spaced by arc length along the planned path,
  both ends included (the paper's "seven waypoints selected from the feasible path").
- **Waypoint error**: distance from a selected waypoint to the closest point of the true
  tip trace (the polyline through the recorded tip positions). Per trial: RMSE and max over
  the waypoints. Over trials: per waypoint, the RMSE over trials (the paper's Fig. 10b). The
  paper's 1.48 mm ("average RMSE for five experiments") is compared with the RMSE over every
  (trial, waypoint) pair, which is both the RMS of the per-trial RMSEs and of the Fig. 10b
  bars (with one trial: that trial's RMSE).
- **Path error**: for every recorded tip position, its distance to the closest point of the
  planned path; RMSE and max over the trial from the first tick whose closest path point
  lies beyond the path's start (the approach from outside the nostril, where the tip begins
  a few mm off the path, is left out).
- **Out-of-plane error**: the tip's distance from the plane gamma_p (phantom z), RMSE.
- Errors in pixels divide by the mm-per-pixel scale of the image on gamma_p.

The tip is mapped from the base into the phantom frame with the TRUE phantom pose, so the
errors are where the tip really went against where the plan lies in the real anatomy
(registration error included). Distances are computed in the phantom frame (rigid maps keep
them), where z is the distance from the plane gamma_p.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.evaluation import geometry
from ctendo_cli.evaluation.inputs import PathForEvaluation, Run

# The paper's reported numbers (Section III), compared in report.md.
PAPER = {
    "waypoint_rmse_mm": 1.48,
    "max_error_px": 3.0,
    "mm_per_px": 0.42,
    "image_time_s": 1.16,
    "image_time_per_trial_s": [1.08, 1.21, 1.20, 1.13, 1.18],
    "recognition_rate_pct": 100.0,
    "success_rate_pct": 100.0,
    "time_to_target_s": 81.0,
    "n_trials": 5,
    "n_waypoints": 7,
    "kinematics_tip_rmse_mm": 1.11,
    "kinematics_wrist_rmse_mm": 0.32,
    "theta_rz": 0.0597,
    "k_c": [0.7255, 0.7255, 0.3435, 0.7793],
}


@dataclass
class TrialResult:
    """Metrics of one trial plus the per-sample series the figures draw.

    Attributes
    ----------
    metrics : dict
        JSON-ready scalars and short lists (see :func:`trial_metrics`).
    waypoint_error_mm : (n,)
    waypoint_closest_phantom : (n, 3)
        For each selected waypoint, the closest point of the tip trace (phantom frame).
    trace_t_s : (M,), trace_phantom : (M, 3)
        The tip trace in the phantom frame (mapped with the run's TRUE phantom pose): the
        ticks with a tip position (all ticks for a simulated run).
    path_distance_mm : (M,)
        Distance of each trace point to the planned path.
    """

    run: Run
    metrics: dict[str, Any]
    waypoint_error_mm: np.ndarray
    waypoint_closest_phantom: np.ndarray
    trace_t_s: np.ndarray
    trace_phantom: np.ndarray
    path_distance_mm: np.ndarray


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _stats_ms(seconds: np.ndarray) -> dict[str, Any]:
    """Stats in ms of the solves that ran (NaN or 0 marks a tick without a QP solve)."""
    s = np.asarray(seconds, dtype=float)
    s = s[np.isfinite(s) & (s > 0)] * 1e3
    if s.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {"n": int(s.size), "mean": float(s.mean()), "median": float(np.median(s)),
            "p95": float(np.percentile(s, 95)), "max": float(s.max())}


def _durations(t_s: np.ndarray) -> np.ndarray:
    """Time each sample stands for (to the next sample; the last one repeats the median step)."""
    if len(t_s) < 2:
        return np.zeros(len(t_s))
    dt = np.diff(t_s)
    return np.concatenate([dt, [float(np.median(dt))]])


def check_started(run: Run, *, min_motion_mm: float) -> None:
    """Raise CtendoError for a run that never started: the tip never moved, or every tick held.

    ``min_motion_mm``: the tip must get at least this far from where it began. Hold ticks
    are those whose status name (run.json) starts with "hold".
    """
    tip = run.tip_base[run.trace_mask]
    moved = float(np.max(np.linalg.norm(tip - tip[0], axis=1)))
    hold_codes = {c for c, n in run.status_names.items() if n.lower().startswith("hold")}
    all_hold = bool(hold_codes) and bool(np.all(np.isin(run.status, list(hold_codes))))
    if all_hold:
        raise CtendoError("the run never started: every tick has status "
                          f"{'/'.join(sorted(run.status_names[c] for c in hold_codes))}",
                          run.source)
    if moved < min_motion_mm:
        raise CtendoError(f"the run never started: the tip moved at most {moved:.3g} mm "
                          f"(less than {min_motion_mm:g} mm)", run.source)


def check_run_matches_path(run: Run, path: PathForEvaluation, *, tolerance_mm: float) -> float:
    """Check the run followed this path.json; returns the distance between the two, mm.

    The run's ``path_base`` is compared (symmetric Hausdorff distance) with path.json mapped
    into the base frame under the run's true phantom pose and under its estimate; the run
    matches when either is within ``tolerance_mm`` (a controller may store either, and may
    resample the path, which leaves the polyline unchanged).
    """
    if run.path_base is None:
        raise CtendoError("the run has no path_base: cannot check it followed the given path",
                          run.source)
    poses = [run.base_from_phantom_true]
    if run.base_from_phantom_est is not None:
        poses.append(run.base_from_phantom_est)
    d = min(geometry.hausdorff(run.path_base, path.in_base(T)) for T in poses)
    if d > tolerance_mm:
        raise CtendoError(f"the run followed a different path than {path.source} "
                          f"(the paths differ by up to {d:.2f} mm, tolerance {tolerance_mm:g} mm)",
                          run.source)
    return d


def check_runs_consistent(runs: list[Run], *, tolerance_mm: float) -> None:
    """Raise CtendoError when the runs did not follow the same path (``path_base``, base frame).

    The runs' true phantom poses may differ (a simulator may perturb the bench per trial):
    each trial is scored in its own phantom frame.
    """
    first = runs[0]
    for r in runs[1:]:
        if r.path_base is not None and first.path_base is not None:
            d = geometry.hausdorff(r.path_base, first.path_base)
            if d > tolerance_mm:
                raise CtendoError(f"runs followed different paths ({first.source} and this run "
                                  f"differ by up to {d:.2f} mm): evaluate runs of one plan "
                                  "together", r.source)


def trial_metrics(run: Run, path_phantom: np.ndarray, waypoints_phantom: np.ndarray, *,
                  mm_per_px: float, clearance_threshold_mm: float,
                  q_min: np.ndarray | None = None, q_max: np.ndarray | None = None,
                  qd_max: np.ndarray | None = None, limit_tolerance: float = 1e-6) -> TrialResult:
    """All metrics of one trial.

    Parameters
    ----------
    run
        The trial.
    path_phantom : (N, 3)
        Planned path in the phantom frame {O_P}, mm. The tip is mapped into this frame with
        the run's TRUE phantom pose, so the error includes the registration error.
    waypoints_phantom : (n, 3)
        Selected waypoints on it (:func:`geometry.equally_spaced`).
    mm_per_px
        Scale of the image on gamma_p, for errors in pixels.
    clearance_threshold_mm
        A tick whose ``min_clearance_mm`` is below this violates the obstacle constraint
        (the paper's d_o); below 0 the scope touches the wall.
    q_min, q_max, qd_max : (11,), optional
        Joint limits (rad) and speed limits (rad/s); when given, ticks outside them are counted.
    limit_tolerance
        Slack on the joint and speed limits (rad, rad/s) before a tick counts as a violation.

    Returns
    -------
    TrialResult
    """
    mask = run.trace_mask
    tip = frames.apply(frames.invert(run.base_from_phantom_true), run.tip_base[mask])
    t = run.t_s[mask]
    # Waypoint error: waypoint -> closest point of the true tip trace.
    wp_err, wp_closest, _ = geometry.closest_points_on_polyline(waypoints_phantom, tip)
    # Path error: every tip sample -> closest point of the planned path.
    path_d, _, path_s = geometry.closest_points_on_polyline(tip, path_phantom)
    beyond = np.flatnonzero(path_s > 1e-6)
    first_on = int(beyond[0]) if beyond.size else 0
    path_on = path_d[first_on:]

    dur = _durations(run.t_s)
    clear = run.min_clearance_mm
    finite_clear = np.isfinite(clear)
    violating = finite_clear & (clear < clearance_threshold_mm)
    contact = finite_clear & (clear < 0.0)

    has_img = (np.isfinite(run.image_time_s) if run.image_time_s is not None
               else np.zeros(run.n_samples, bool))
    measured = np.all(np.isfinite(run.tip_measured_base), axis=1)
    detected = has_img & measured
    n_img = int(has_img.sum())
    both = measured & np.all(np.isfinite(run.tip_true_base), axis=1)
    loc_err = np.linalg.norm(run.tip_measured_base[both] - run.tip_true_base[both], axis=1)

    joint_viol = speed_viol = None
    if q_min is not None and q_max is not None:
        joint_viol = int(np.sum(np.any((run.q < np.asarray(q_min) - limit_tolerance)
                                       | (run.q > np.asarray(q_max) + limit_tolerance), axis=1)))
    if qd_max is not None:
        speed_viol = int(np.sum(np.any(np.abs(run.q_dot) > np.asarray(qd_max) + limit_tolerance,
                                       axis=1)))

    counts: dict[str, int] = {}
    for code, c in zip(*np.unique(run.status, return_counts=True)):
        counts[run.status_names.get(int(code), str(int(code)))] = int(c)

    s = run.summary
    ttt = s.get("time_to_target_s")
    det = s.get("detection") if isinstance(s.get("detection"), dict) else {}
    det_counts = {k: int(v) for k, v in det.items()
                  if isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer()}
    m: dict[str, Any] = {
        "name": run.name,
        "run": str(run.source),
        "n_samples": run.n_samples,
        "tip_source": run.tip_source,
        "duration_s": float(run.t_s[-1] - run.t_s[0]),
        "success": bool(s["success"]) if "success" in s else None,
        "time_to_target_s": None if ttt is None else float(ttt),
        "faults": s.get("faults", []),
        "final_status": (str(s["final_status"]) if "final_status" in s
                         else run.status_names.get(int(run.status[-1]), str(int(run.status[-1])))),
        "waypoint_error_mm": wp_err.tolist(),
        "waypoint_error_px": (wp_err / mm_per_px).tolist(),
        "waypoint_rmse_mm": _rms(wp_err),
        "waypoint_max_mm": float(wp_err.max()),
        "waypoint_rmse_px": _rms(wp_err) / mm_per_px,
        "waypoint_max_px": float(wp_err.max()) / mm_per_px,
        "path_rmse_mm": _rms(path_on),
        "path_max_mm": float(path_on.max()),
        "path_rmse_px": _rms(path_on) / mm_per_px,
        "path_max_px": float(path_on.max()) / mm_per_px,
        "approach_ticks_excluded": first_on,
        "out_of_plane_rmse_mm": _rms(tip[:, 2]),
        "final_error_mm": float(np.linalg.norm(tip[-1] - path_phantom[-1])),
        "n_images": n_img,
        "n_detected": int(detected.sum()),
        "detection_counts": det_counts,
        "recognition_rate_pct": (100.0 * detected.sum() / n_img) if n_img else None,
        "image_time_mean_s": (float(np.mean(run.image_time_s[has_img])) if n_img else None),
        "tip_localisation_rmse_mm": _rms(loc_err) if loc_err.size else None,
        "min_clearance_mm": float(np.min(clear[finite_clear])) if finite_clear.any() else None,
        "clearance_threshold_mm": float(clearance_threshold_mm),
        "clearance_violation_ticks": int(violating.sum()),
        "clearance_violation_time_s": float(dur[violating].sum()),
        "contact_ticks": int(contact.sum()),
        "joint_limit_violation_ticks": joint_viol,
        "speed_limit_violation_ticks": speed_viol,
        "solve_time_ms": _stats_ms(run.solve_time_s),
        "status_counts": counts,
    }
    return TrialResult(run=run, metrics=m, waypoint_error_mm=wp_err,
                       waypoint_closest_phantom=wp_closest, trace_t_s=t, trace_phantom=tip,
                       path_distance_mm=path_d)


def _mean_std(values: list[float | None]) -> dict[str, Any]:
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None}
    return {"n": int(v.size), "mean": float(v.mean()), "std": float(v.std(ddof=0)),
            "min": float(v.min()), "max": float(v.max())}


_AVERAGED = ("waypoint_rmse_mm", "waypoint_max_mm", "waypoint_rmse_px", "waypoint_max_px",
             "path_rmse_mm", "path_max_mm", "path_rmse_px", "path_max_px",
             "out_of_plane_rmse_mm", "final_error_mm", "time_to_target_s",
             "image_time_mean_s", "recognition_rate_pct", "tip_localisation_rmse_mm",
             "min_clearance_mm", "duration_s")


def summarize(results: list[TrialResult], *, mm_per_px: float) -> dict[str, Any]:
    """Statistics over trials.

    ``waypoint_rmse_over_trials_mm`` (n,): per selected waypoint, the RMSE of its error over
    trials (Fig. 10b); ``waypoint_rmse_mm`` the RMSE over every (trial, waypoint) pair
    (compared with the paper's 1.48 mm); ``mean_of_waypoint_rmse_mm`` the plain mean of the
    per-waypoint RMSEs (another reading of the paper's "average").
    """
    errs = np.vstack([r.waypoint_error_mm for r in results])  # (trials, n)
    per_wp = np.sqrt(np.mean(errs ** 2, axis=0))
    ms = [r.metrics for r in results]
    succ = [m["success"] for m in ms if m["success"] is not None]
    n_img = sum(m["n_images"] for m in ms)
    n_det = sum(m["n_detected"] for m in ms)
    solve = np.concatenate([r.run.solve_time_s for r in results])
    out: dict[str, Any] = {
        "n_trials": len(results),
        "waypoint_rmse_over_trials_mm": per_wp.tolist(),
        "waypoint_rmse_over_trials_px": (per_wp / mm_per_px).tolist(),
        "waypoint_rmse_mm": _rms(errs),
        "waypoint_rmse_px": _rms(errs) / mm_per_px,
        "mean_of_waypoint_rmse_mm": float(per_wp.mean()),
        "max_waypoint_error_mm": float(errs.max()),
        "max_waypoint_error_px": float(errs.max()) / mm_per_px,
        "success_rate_pct": (100.0 * sum(succ) / len(succ)) if succ else None,
        "n_success": int(sum(succ)),
        "recognition_rate_pct": (100.0 * n_det / n_img) if n_img else None,
        "n_images": int(n_img),
        "n_detected": int(n_det),
        "min_clearance_mm": _mean_std([m["min_clearance_mm"] for m in ms])["min"],
        "clearance_violation_ticks": int(sum(m["clearance_violation_ticks"] for m in ms)),
        "contact_ticks": int(sum(m["contact_ticks"] for m in ms)),
        "joint_limit_violation_ticks": (None if any(m["joint_limit_violation_ticks"] is None
                                                    for m in ms)
                                        else int(sum(m["joint_limit_violation_ticks"]
                                                     for m in ms))),
        "speed_limit_violation_ticks": (None if any(m["speed_limit_violation_ticks"] is None
                                                    for m in ms)
                                        else int(sum(m["speed_limit_violation_ticks"]
                                                     for m in ms))),
        "solve_time_ms": _stats_ms(solve),
        "per_metric": {k: _mean_std([m[k] for m in ms]) for k in _AVERAGED},
    }
    return out


def kinematics_summary(calibration: dict[str, Any]) -> dict[str, Any]:
    """The calibration's identified terms and its RMSEs (kinematics verification, Fig. 6).

    Reads calibration.json (CALIBRATION): ``theta_rz``, ``k_c`` and, where present, the tip
    and wrist RMSEs before and after compensation.
    """
    def num(*keys: str) -> float | None:
        for k in keys:
            v = calibration.get(k)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                return float(v)
        return None

    return {
        "theta_rz": float(calibration["theta_rz"]),
        "k_c": [float(x) for x in np.ravel(calibration["k_c"])],
        "tip_rmse_before_mm": num("tip_rmse_before_mm", "rmse_tip_before_mm"),
        "tip_rmse_after_mm": num("tip_rmse_after_mm", "rmse_tip_after_mm"),
        "wrist_rmse_before_mm": num("wrist_rmse_before_mm", "rmse_wrist_before_mm"),
        "wrist_rmse_after_mm": num("wrist_rmse_after_mm", "rmse_wrist_after_mm"),
    }


def trajectory_rmse(measured: np.ndarray, model: np.ndarray) -> float:
    """RMSE of the point distances between two (P, 3) trajectories, mm."""
    return _rms(np.linalg.norm(np.asarray(measured) - np.asarray(model), axis=1))


@dataclass
class Evaluation:
    """Everything :func:`evaluate_trials` computed, for the report and the figures.

    Attributes
    ----------
    results : one :class:`TrialResult` per run, in the order given
    summary : statistics over trials (:func:`summarize`)
    path_phantom : (N, 3)
        Planned path in the phantom frame (z = 0 on the plane gamma_p).
    waypoints_phantom : (n, 3), waypoint_arc_mm : (n,)
        The selected waypoints and their arc lengths along the path.
    path_distance_to_run_mm : per run, how far the run's own path_base lies from path.json.
    """

    results: list[TrialResult]
    summary: dict[str, Any]
    path_phantom: np.ndarray
    waypoints_phantom: np.ndarray
    waypoint_arc_mm: np.ndarray
    path_distance_to_run_mm: list[float]


def evaluate_trials(runs: list[Run], path: PathForEvaluation, *, n_waypoints: int,
                    mm_per_px: float, clearance_threshold_mm: float, path_tolerance_mm: float,
                    min_motion_mm: float, q_min: np.ndarray | None = None,
                    q_max: np.ndarray | None = None, qd_max: np.ndarray | None = None,
                    limit_tolerance: float = 1e-6) -> Evaluation:
    """Check the runs belong together and to ``path``, then compute every metric.

    Raises
    ------
    CtendoError
        No runs, a run that never started, a run that followed another path, or runs that
        differ from each other (path or bench set-up).
    """
    if not runs:
        raise CtendoError("no runs to evaluate")
    for r in runs:
        check_started(r, min_motion_mm=min_motion_mm)
    dists = [check_run_matches_path(r, path, tolerance_mm=path_tolerance_mm) for r in runs]
    check_runs_consistent(runs, tolerance_mm=path_tolerance_mm)
    waypoints, s = geometry.equally_spaced(path.waypoints_phantom, n_waypoints)
    results = [trial_metrics(r, path.waypoints_phantom, waypoints, mm_per_px=mm_per_px,
                             clearance_threshold_mm=clearance_threshold_mm, q_min=q_min,
                             q_max=q_max, qd_max=qd_max, limit_tolerance=limit_tolerance)
               for r in runs]
    return Evaluation(results=results, summary=summarize(results, mm_per_px=mm_per_px),
                      path_phantom=path.waypoints_phantom, waypoints_phantom=waypoints,
                      waypoint_arc_mm=s, path_distance_to_run_mm=dists)
