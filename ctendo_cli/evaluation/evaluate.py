"""The evaluate stage: metrics document, figures and report from checked runs.

``ctendo evaluate`` loads the inputs, calls :func:`~ctendo_cli.evaluation.metrics.evaluate_trials`
and then :func:`write_outputs` here, which writes every file through one
:class:`~ctendo_cli.io.artifacts.StagedOutputs` (all or nothing).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pydantic import Field

from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.evaluation import figures, metrics
from ctendo_cli.evaluation.inputs import PathForEvaluation
from ctendo_cli.evaluation.report import render_report
from ctendo_cli.io.artifacts import METRICS, Manifest, StagedOutputs, sha256_file, write_json


class EvaluateConfig(StrictModel):
    """``configs/evaluate.toml``: how trials are scored and drawn (mm, s)."""

    n_waypoints: int = Field(7, ge=2, le=1000)
    path_tolerance_mm: float = Field(1.0, gt=0.0)
    min_motion_mm: float = Field(1.0, gt=0.0)
    clearance_threshold_mm: float | None = None
    limit_tolerance: float = Field(1e-3, ge=0.0)
    background_spacing_mm: float = Field(0.2, gt=0.0)
    background_margin_mm: float = Field(8.0, ge=0.0)
    mm_per_px: float | None = Field(None, gt=0.0)


def load_evaluate_config(overrides: dict | None = None) -> EvaluateConfig:
    """``configs/evaluate.toml``, the user's ``[evaluate]`` table, then flags."""
    return load_section("evaluate", EvaluateConfig, overrides)


@dataclass(frozen=True)
class KinematicsTrajectories:
    """Measured and model trajectories of the calibration poses, for Fig. 6 (mm, ``frame``).

    ``tip_*`` and ``wrist_*`` are (P, 3); the wrist ones may be None (no wrist marker).
    """

    tip_measured: np.ndarray
    tip_model: np.ndarray
    wrist_measured: np.ndarray | None
    wrist_model: np.ndarray | None
    tip_uncompensated: np.ndarray | None
    frame: str
    source: str

    @property
    def tip_rmse_mm(self) -> float:
        return metrics.trajectory_rmse(self.tip_measured, self.tip_model)

    @property
    def wrist_rmse_mm(self) -> float | None:
        if self.wrist_measured is None or self.wrist_model is None:
            return None
        return metrics.trajectory_rmse(self.wrist_measured, self.wrist_model)

    def summary(self) -> dict[str, Any]:
        """RMSEs of the drawn trajectories, for metrics.json (they should match the calibration's)."""
        return {"figure_tip_rmse_mm": self.tip_rmse_mm, "figure_wrist_rmse_mm": self.wrist_rmse_mm,
                "figure_n_poses": int(len(self.tip_measured)), "figure_source": self.source}


# A callable that makes the plane background for a window, or None for no background.
BackgroundFn = Callable[[tuple[float, float], tuple[float, float], float], figures.PlaneImage]

FIGURE_CAPTIONS = {
    "fig10a_paths.png": "Planned path (red dashed) with the {n} selected waypoints (numbered "
                        "circles) and the true tip trace of each trial (coloured lines; crosses: "
                        "the trace point closest to each waypoint), on the plane gamma_p over "
                        "{background} (paper Fig. 10a).",
    "fig10b_waypoint_rmse.png": "Tip error at each selected waypoint: RMSE over trials (bars), "
                                "each trial's error (dots), our RMSE over all and the paper's 1.48 mm "
                                "and 3 px (paper Fig. 10b).",
    "error_clearance.png": "Distance of the true tip to the planned path (top) and smallest "
                           "clearance of the scope body to the cavity wall with the constraint "
                           "d_o (bottom), over time, per trial.",
    "fig6_kinematics.png": "Kinematics verification: measured marker positions against the "
                           "compensated kinematic model for the endoscope tip (a: 3-D, c: x-y "
                           "plane) and the wrist joints (b) (paper Fig. 6).",
}


def metrics_document(ev: metrics.Evaluation, path: PathForEvaluation, *, mm_per_px: float,
                     mm_per_px_source: str, clearance_threshold_mm: float,
                     clearance_threshold_source: str, kinematics: dict[str, Any] | None,
                     inputs: dict[str, Any]) -> dict[str, Any]:
    """The METRICS payload: ``trials`` (one dict per run), ``summary`` and their context."""
    return {
        "trials": [r.metrics for r in ev.results],
        "summary": ev.summary,
        "paper": metrics.PAPER,
        "kinematics": kinematics,
        "mm_per_px": float(mm_per_px),
        "mm_per_px_source": mm_per_px_source,
        "clearance_threshold_mm": float(clearance_threshold_mm),
        "clearance_threshold_source": clearance_threshold_source,
        "waypoints": {"n": int(len(ev.waypoints_phantom)),
                      "arc_length_mm": ev.waypoint_arc_mm.tolist(),
                      "plane_mm": ev.waypoints_phantom[:, :2].tolist()},
        "path": {"file": str(path.source), "sha256": path.sha256,
                 "length_mm": float(ev.waypoint_arc_mm[-1]),
                 "run_path_distance_mm": [float(d) for d in ev.path_distance_to_run_mm]},
        "inputs": inputs,
        "frame": "base", "units": "mm, s",
    }


def _plane_window(pts_plane: np.ndarray, margin_mm: float) -> tuple[tuple[float, float],
                                                                   tuple[float, float]]:
    lo, hi = pts_plane.min(axis=0) - margin_mm, pts_plane.max(axis=0) + margin_mm
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def write_outputs(out_dir: Path, ev: metrics.Evaluation, doc: dict[str, Any], *,
                  config: EvaluateConfig, background: BackgroundFn | None,
                  background_label: str, kinematics_traj: KinematicsTrajectories | None,
                  manifest: Manifest) -> list[Path]:
    """Write the figures, report.md and metrics.json into ``out_dir``, all or nothing.

    Returns the written paths, report.md first.
    """
    out_dir = Path(out_dir)
    path_plane = ev.path_phantom[:, :2]
    traces = [r.trace_phantom[:, :2] for r in ev.results]
    names = [r.run.name for r in ev.results]
    mm_per_px = doc["mm_per_px"]
    n = len(ev.waypoints_phantom)
    made: list[tuple[str, str, Path]] = []  # (file name, caption, temporary path)
    with StagedOutputs() as out:
        def target(name: str) -> Path:
            return out.path(out_dir / name)

        bg = None
        if background is not None:
            xr, yr = _plane_window(np.vstack([path_plane, *traces]), config.background_margin_mm)
            bg = background(xr, yr, config.background_spacing_mm)
        name = "fig10a_paths.png"
        made.append((name, FIGURE_CAPTIONS[name].format(n=n, background=background_label),
                     figures.plot_plane_traces(
                         target(name), path_plane=path_plane,
                         waypoints_plane=ev.waypoints_phantom[:, :2], traces_plane=traces,
                         closest_plane=[r.waypoint_closest_phantom[:, :2] for r in ev.results],
                         names=names, mm_per_px=mm_per_px, background=bg)))
        name = "fig10b_waypoint_rmse.png"
        made.append((name, FIGURE_CAPTIONS[name], figures.plot_waypoint_rmse(
            target(name), errors_mm=np.vstack([r.waypoint_error_mm for r in ev.results]),
            names=names, mm_per_px=mm_per_px, paper_rmse_mm=metrics.PAPER["waypoint_rmse_mm"],
            paper_max_px=metrics.PAPER["max_error_px"])))
        name = "error_clearance.png"
        made.append((name, FIGURE_CAPTIONS[name], figures.plot_error_clearance(
            target(name), t_s=[r.trace_t_s for r in ev.results], clearance_t_s=[r.run.t_s for r in ev.results],
            path_error_mm=[r.path_distance_mm for r in ev.results],
            clearance_mm=[r.run.min_clearance_mm for r in ev.results], names=names,
            threshold_mm=doc["clearance_threshold_mm"])))
        if kinematics_traj is not None:
            k = kinematics_traj
            name = "fig6_kinematics.png"
            made.append((name, FIGURE_CAPTIONS[name] + f" Data: {k.source}.",
                         figures.plot_kinematics(
                             target(name), tip_measured=k.tip_measured, tip_model=k.tip_model,
                             wrist_measured=k.wrist_measured, wrist_model=k.wrist_model,
                             tip_rmse_mm=k.tip_rmse_mm, wrist_rmse_mm=k.wrist_rmse_mm,
                             paper_tip_rmse_mm=metrics.PAPER["kinematics_tip_rmse_mm"],
                             paper_wrist_rmse_mm=metrics.PAPER["kinematics_wrist_rmse_mm"],
                             tip_uncompensated=k.tip_uncompensated, frame=k.frame)))
        captions = [(f, c) for f, c, _ in made]
        doc = dict(doc, figures=dict(captions))
        report_tmp = target("report.md")
        report_tmp.write_text(render_report(doc, captions))
        manifest.outputs["report.md"] = sha256_file(report_tmp)
        for f, _, tmp in made:
            manifest.outputs[f] = sha256_file(tmp)
        write_json(target("metrics.json"), METRICS, doc, manifest=manifest)
    return [out_dir / "report.md", out_dir / "metrics.json"] + [out_dir / f for f, _, _ in made]


def resolve_mm_per_px(config: EvaluateConfig, path: PathForEvaluation, *,
                      image_map: Any | None, image_map_source: Path | None) -> tuple[float, str]:
    """The image scale on gamma_p (mm/px) and where it came from.

    Order: ``config.mm_per_px`` (flag or config file); the image map's local scale averaged
    over the planned path's pixels (``image_map``: an
    :class:`~ctendo_cli.calibration.image_map.ImageMap`); the C-arm's ``pixel_mm_at_iso``
    (configs/setup.toml).
    """
    if config.mm_per_px is not None:
        return float(config.mm_per_px), "set by --mm-per-px / [evaluate] mm_per_px"
    if image_map is not None:
        uv = image_map.to_image(path.waypoints_phantom[:, :2])
        return (float(np.mean([image_map.mm_per_pixel(p) for p in uv])),
                f"the image map {image_map_source}, local scale along the path")
    from ctendo_cli.phantom.setup import load_setup_config

    return (float(load_setup_config().carm.pixel_mm_at_iso),
            "the C-arm's pixel_mm_at_iso in configs/setup.toml (no --image-map given)")


def resolve_clearance_threshold(config: EvaluateConfig, path: PathForEvaluation
                                ) -> tuple[float, str]:
    """The clearance (mm) under which a tick violates the obstacle constraint, and its source."""
    if config.clearance_threshold_mm is not None:
        return float(config.clearance_threshold_mm), "set by --clearance-threshold"
    if path.d_o_mm is not None:
        return float(path.d_o_mm), f"d_o of {path.source.name}"
    return 0.0, "path.json has no d_o_mm: contact only"


def volume_background(volume: Any, path: PathForEvaluation, *, kind: str) -> BackgroundFn:
    """A background maker for Fig. 10a from a CT (``.hu``) or a cavity artifact (``mask``)."""
    if kind == "ct":
        data, ijk_to_lps = volume.hu, volume.ijk_to_lps
    else:
        data, ijk_to_lps = volume["mask"], volume["ijk_to_lps"]

    def make(x_range: tuple[float, float], y_range: tuple[float, float],
             spacing_mm: float) -> figures.PlaneImage:
        return figures.sample_on_plane(data, np.asarray(ijk_to_lps, float), path.ct_from_plane,
                                       x_range_mm=x_range, y_range_mm=y_range,
                                       spacing_mm=spacing_mm, kind=kind)

    return make


def joint_limits(robot_urdf=None) -> dict[str, np.ndarray]:
    """Joint limits q_min, q_max (rad) and speed limits qd_max (rad/s) of the system with the
    arm of ``robot_urdf`` (default: the built-in Rizon 4)."""
    from ctendo_cli.kinematics.system import load_system

    system = load_system(robot_urdf=robot_urdf)
    return {"q_min": np.asarray(system.q_min, float), "q_max": np.asarray(system.q_max, float),
            "qd_max": np.asarray(system.qd_max, float)}


def kinematics_trajectories(calibration: dict[str, Any], calibration_path: Path, *,
                            calib_data: Path | None) -> KinematicsTrajectories | None:
    """Measured vs model tip and wrist trajectories of the calibration poses (Fig. 6).

    Recomputed from ``calib-data.npz`` (``--calib-data``) with the compensation of
    calibration.json: the measured tip and wrist markers expressed in the endoscope marker
    frame {O_E} (as ``ctendo calibrate`` does), against the endoscope model with and without
    the compensation terms. None without calib-data.
    """
    if calib_data is None:
        return None
    from ctendo_cli.calibration import kinematic
    from ctendo_cli.io.artifacts import CALIB_DATA, read_npz
    from ctendo_cli.kinematics.endoscope import tip_and_wrist
    from ctendo_cli.kinematics.endoscope_config import EndoscopeConfig
    from ctendo_cli.kinematics.system import N_ARM, load_compensation, load_system

    art = read_npz(calib_data, CALIB_DATA)
    data = kinematic.validate_calib_data(calib_data, art.arrays, art.meta)
    comp = load_compensation(calibration_path)
    # The scope model the calibration was fitted with (calibration.json keeps it).
    endo = calibration.get("endoscope")
    geom = load_system(endoscope_config=EndoscopeConfig(**endo) if isinstance(endo, dict)
                       else None).geometry
    tip_m, wrist_m, _ = kinematic._markers_in_endo(data)
    q_cmd = data.q_cmd[:, N_ARM:]
    tip_model, wrist_model = tip_and_wrist(geom, comp.geometric(q_cmd), comp.theta_rz)
    tip_raw, _ = tip_and_wrist(geom, q_cmd, 0.0)
    return KinematicsTrajectories(
        tip_measured=tip_m, tip_model=tip_model, wrist_measured=wrist_m,
        wrist_model=wrist_model, tip_uncompensated=tip_raw,
        frame="endoscope marker frame {O_E}",
        source=f"{calib_data} with the compensation of {calibration_path}")
