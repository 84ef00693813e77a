"""Reading what ``run-control`` consumes, validated, into one object.

path.json (the plan on gamma_p), cavity.npz (the SDF), frames.json (the registered phantom
pose), calibration.json (optional: compensation terms of the controller's model) and
image_map.json (K, for image feedback). Every reader raises
:class:`~ctendo_cli.errors.CtendoError` naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError


@dataclass
class ControlInputs:
    """Inputs of one run.

    Attributes
    ----------
    waypoints_plane : (N, 2) mm
    ct_from_phantom : (4, 4)
    d_o_mm : float
    sdf : SignedDistanceField (CT-LPS)
    base_from_phantom_est : (4, 4)
    compensation : Compensation of the controller's model (identity when uncalibrated)
    calibrated : bool
    image_map : ImageMap or None
    sources : list of the files read (for the manifest)
    registration_tre_mm : float or None
        The registration's predicted TRE of base_from_phantom along the path (RMS 3-D
        length, largest over the path; frames.json ``tre``), None when not stated.
    """

    waypoints_plane: np.ndarray
    ct_from_phantom: np.ndarray
    d_o_mm: float
    sdf: object
    base_from_phantom_est: np.ndarray
    compensation: object
    calibrated: bool
    image_map: object | None
    sources: list[Path]
    registration_tre_mm: float | None = None


def load_inputs(*, path: Path, cavity: Path, frames_json: Path, calibration: Path | None,
                image_map: Path | None, uncalibrated: bool = False,
                default_d_o_mm: float = 0.5) -> ControlInputs:
    """Read and check the inputs (see the module docstring)."""
    from ctendo_cli.segmentation.cavity_io import read_cavity
    from ctendo_cli.kinematics.system import Compensation, load_compensation
    from ctendo_cli.planning.path_io import load_path
    from ctendo_cli.registration.frame_graph import FrameGraph
    from ctendo_cli.segmentation.sdf import SignedDistanceField

    planned = load_path(path)
    wp = np.asarray(planned.waypoints_plane, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 2 or not np.all(np.isfinite(wp)):
        raise CtendoError("waypoints_plane must be N >= 2 finite (x, y) points", path)
    if float(np.sum(np.linalg.norm(np.diff(wp, axis=0), axis=1))) < 1.0:
        raise CtendoError("the path is shorter than 1 mm", path)
    ct_from_phantom = np.asarray(planned.ct_from_plane, dtype=float)
    if not frames.is_rigid(ct_from_phantom, tol=1e-5):
        raise CtendoError("ct_from_plane is not a rigid transform", path)
    d_o = float(planned.d_o_mm) if np.isfinite(planned.d_o_mm) else default_d_o_mm
    cav = read_cavity(cavity)
    try:
        sdf = SignedDistanceField.from_cavity(cav)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise CtendoError(f"bad cavity grid: {exc}", cavity) from None
    graph = FrameGraph.from_json(frames_json)
    _check_path_in_cavity(path, planned, sdf)
    _check_same_plan(path, frames_json, graph, ct_from_phantom)
    try:
        bfp = np.asarray(graph.get("base", "phantom"), dtype=float)
    except (KeyError, ValueError, CtendoError) as exc:
        raise CtendoError(f"no base_from_phantom in the frame graph ({exc})", frames_json) from None
    if not frames.is_rigid(bfp, tol=1e-5):
        raise CtendoError("base_from_phantom is not a rigid transform", frames_json)
    sources = [path, cavity, frames_json]
    if calibration is not None and not uncalibrated:
        comp, calibrated = load_compensation(calibration), True
        sources.append(calibration)
    else:
        comp, calibrated = Compensation.identity(), False
    imap = None
    if image_map is not None:
        from ctendo_cli.calibration.image_map import load_image_map

        imap = load_image_map(image_map)
        sources.append(image_map)
    return ControlInputs(wp, ct_from_phantom, d_o, sdf, bfp, comp, calibrated, imap, sources,
                         predicted_tre_mm(frames_json))


def predicted_tre_mm(frames_json: Path) -> float | None:
    """RMS TRE (mm) of base_from_phantom along the path, else at the targets, from frames.json."""
    from ctendo_cli.io.artifacts import load_json_file

    tre = (load_json_file(frames_json).get("tre") or {}).get("base_from_phantom") or {}
    path = tre.get("path") or {}
    if isinstance(path.get("max_rms_mm"), (int, float)):
        return float(path["max_rms_mm"])
    rms = [t.get("rms_mm") for t in (tre.get("targets") or {}).values() if isinstance(t, dict)]
    rms = [float(r) for r in rms if isinstance(r, (int, float))]
    return max(rms) if rms else None


def margin_shortfall(registration_tre_mm: float | None, qp) -> str | None:
    """A warning when the dampers' extra margin does not cover the registration's 2 sigma.

    The single C-arm view cannot see the registration error out of the image plane, so the
    model's body points may sit that much closer to a wall than the controller thinks; per
    axis its sigma is the predicted RMS 3-D TRE / sqrt(3). ``qp`` is the ``[qp]`` config.
    """
    if registration_tre_mm is None:
        return None
    two_sigma = 2.0 * registration_tre_mm / np.sqrt(3.0)
    kept = qp.margin_mm + qp.slack_margin_mm
    if two_sigma <= kept:
        return None
    return (f"the registration's predicted error out of the image plane (2 sigma "
            f"{two_sigma:.2f} mm) exceeds the dampers' extra margin ({kept:.2f} mm): the true "
            f"clearance may drop below d_o; capture more marker frames, or raise "
            f"[control.qp] slack_margin_mm (used only where the plan has room)")


# Pre-flight tolerances: the planner keeps every point of the path at least the required
# clearance (d_o + scope radius) from the wall on the same SDF, so a shortfall beyond the
# interpolation error of the SDF means the path and the cavity do not belong together.
PREFLIGHT_CLEARANCE_TOL_MM = 0.5
PREFLIGHT_STEP_MM = 0.5
SAME_PLAN_TOL_MM = 1.0


def _check_path_in_cavity(path: Path, planned, sdf) -> None:
    """Exit-1 error naming the first waypoint whose stretch of the path (sampled every
    :data:`PREFLIGHT_STEP_MM`) leaves the cavity or its required clearance."""
    lps = np.asarray(planned.waypoints_lps, dtype=float)
    need = float(planned.required_clearance_mm)
    for i in range(len(lps)):
        a, b = lps[i], lps[min(i + 1, len(lps) - 1)]
        n = max(int(np.ceil(np.linalg.norm(b - a) / PREFLIGHT_STEP_MM)), 1)
        pts = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        d = np.asarray(sdf.distance(pts), dtype=float)
        if np.any(d < need - PREFLIGHT_CLEARANCE_TOL_MM):
            worst = float(d.min())
            where = "outside the cavity" if worst < 0 else f"{worst:.2f} mm from the wall"
            raise CtendoError(f"waypoint {i} of {len(lps)}: the path runs {where}, below the "
                              f"required clearance {need:.2f} mm (d_o + scope radius); this "
                              "path does not fit this cavity (plan again on it)", path)


def _check_same_plan(path: Path, frames_json: Path, graph, ct_from_phantom: np.ndarray) -> None:
    """frames.json's phantom -> CT pose (from the path ``register`` was given) must be this
    path's ``ct_from_plane``: the registration and the plan belong to one set-up."""
    try:
        registered = np.asarray(graph.get("ct", "phantom"), dtype=float)
    except (KeyError, ValueError, CtendoError):
        return  # a graph without the CT link (registered without --path): nothing to compare
    probe = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0], [0.0, 50.0, 0.0]])
    gap = float(np.max(np.linalg.norm(frames.apply(registered, probe)
                                      - frames.apply(ct_from_phantom, probe), axis=1)))
    if gap > SAME_PLAN_TOL_MM:
        raise CtendoError(f"registered with another plan: its phantom -> CT pose differs from "
                          f"{path.name}'s ct_from_plane by {gap:.1f} mm (register again with "
                          "--path of this plan)", frames_json)
