"""Systems registration of the bench (paper: Systems Registration): camera -> every frame -> base.

The stereo camera measures the markers of each rigid body in its own frame, so each body gives
``camera_from_body`` by point registration. The robot's kinematics give ``base_from_endo`` at
the joint configuration measured with the markers. Then, everything unified on the robot
base (the paper's T_A^B = T_E^B T_P^E T_A^P):

    endo_from_phantom = inv(camera_from_endo) @ camera_from_phantom
    phantom_from_carm = inv(camera_from_phantom) @ camera_from_carm
    base_from_camera  = base_from_endo @ inv(camera_from_endo)
    base_from_phantom = base_from_endo @ endo_from_phantom
    base_from_carm    = base_from_endo @ endo_from_phantom @ phantom_from_carm

Predicted TRE of a composed transform at a point is the sum of the contributing
registrations' first-order error covariances at that point (each evaluated in its body's
frame, rotated into the camera frame; independent markers, so variances add). The kinematic
``base_from_endo`` is taken as exact here (its errors are the calibration stage's business).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.frames import FrameTransform
from ctendo_cli.registration.config import RegisterConfig
from ctendo_cli.registration.frame_graph import FrameGraph
from ctendo_cli.registration.markers import MarkerBody, MarkerSet
from ctendo_cli.registration.rigid import (Rejection, fit_rigid, fit_rigid_robust,
                                           transform_error)
from ctendo_cli.registration.tre import (estimate_fle_mm, expected_fre_rms_mm, expected_norm_mm,
                                         tre_covariance)

#: The transforms every frames.json holds (to, from).
CORE_TRANSFORMS = (("base", "endo"), ("endo", "phantom"), ("phantom", "carm"), ("base", "camera"),
                   ("base", "phantom"), ("base", "carm"))


@dataclass(frozen=True)
class BodyRegistration:
    """``camera_from_body`` of one marker body and how well its markers agree.

    ``kept`` indexes ``body.ids``; ``residuals_mm`` are the kept markers' residuals.
    """

    body: MarkerBody
    camera_from_body: np.ndarray
    kept: np.ndarray
    rejected: list[Rejection]
    residuals_mm: np.ndarray
    threshold_mm: float | None

    @property
    def fre_rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_mm ** 2)))

    def fle_eff_mm(self, fle_frame_mm: float) -> np.ndarray:
        """(K,) FLE of the kept markers' averaged positions (``fle / sqrt(frames)``)."""
        return fle_frame_mm / np.sqrt(self.body.n_frames[self.kept])

    def covariance_camera(self, points_body: np.ndarray, fle_frame_mm: float) -> np.ndarray:
        """(M, 3, 3) first-order error covariance (mm^2), camera frame, of mapped body points."""
        cov = tre_covariance(self.body.body_mm[self.kept], points_body,
                             self.fle_eff_mm(fle_frame_mm),
                             weights=self.body.weights[self.kept])
        R = self.camera_from_body[:3, :3]
        return R @ cov @ R.T


def register_body(body: MarkerBody, *, config: RegisterConfig,
                  fle_frame_mm: float | None) -> BodyRegistration:
    """Register one body, dropping displaced markers when ``config.reject_outliers``."""
    P, Q, w = body.body_mm, body.measured_mm, body.weights
    if not config.reject_outliers or config.max_rejections_per_body == 0:
        fit = fit_rigid(P, Q, weights=w)
        return BodyRegistration(body, fit.ref_from_body, np.arange(len(P)), [], fit.residuals_mm,
                                None)
    fle = fle_frame_mm if fle_frame_mm is not None else config.outlier_fle_mm
    robust = fit_rigid_robust(P, Q, threshold_mm=config.outlier_threshold_mm,
                              collinear_tol_mm=config.collinear_tol_mm,
                              fle_mm=fle / np.sqrt(body.n_frames),
                              fle_factor=config.outlier_fle_factor, weights=w,
                              max_drops=config.max_rejections_per_body)
    return BodyRegistration(body, robust.fit.ref_from_body, robust.kept, robust.rejected,
                            robust.fit.residuals_mm, config.outlier_threshold_mm)


@dataclass
class BenchRegistration:
    """Everything ``ctendo register`` reports; :meth:`payload` is the frames.json content."""

    graph: FrameGraph
    bodies: dict[str, BodyRegistration]
    fle: dict[str, Any]
    tre: dict[str, Any]
    plane: dict[str, Any] | None
    cross_check: dict[str, Any] | None
    truth_error: dict[str, Any] | None
    extra: dict[str, Any] = field(default_factory=dict)

    def rejected(self) -> list[dict[str, Any]]:
        out = []
        for frame, b in self.bodies.items():
            for r in b.rejected:
                out.append({"body": b.body.name, "frame": frame, "id": b.body.ids[r.index],
                            "loo_residual_mm": r.loo_residual_mm,
                            "threshold_mm": r.threshold_mm,
                            "fre_before_mm": r.fre_before_mm, "fre_after_mm": r.fre_after_mm,
                            "ambiguous": r.ambiguous})
        return out

    def payload(self) -> dict[str, Any]:
        fle_used = self.fle["used_mm"]
        bodies = {}
        for frame, b in self.bodies.items():
            ids = b.body.ids
            kept_ids = [ids[i] for i in b.kept]
            fle_eff = float(np.sqrt(np.mean(b.fle_eff_mm(fle_used) ** 2)))
            bodies[frame] = {
                "name": b.body.name, "frame": frame, "n_markers": len(ids),
                "kept": kept_ids, "unseen": list(b.body.unseen),
                "rejected": [ids[r.index] for r in b.rejected],
                "fre_rms_mm": b.fre_rms_mm,
                "fre_expected_rms_mm": expected_fre_rms_mm(len(kept_ids), fle_eff),
                "residuals_mm": dict(zip(kept_ids, map(float, b.residuals_mm))),
                "n_frames": dict(zip(ids, map(int, b.body.n_frames))),
                "spread_mm": dict(zip(ids, map(float, b.body.spread_mm))),
                "outlier_threshold_floor_mm": b.threshold_mm,
                "camera_from_body": b.camera_from_body,
            }
        return {
            "units": "mm",
            **self.graph.to_json_payload(),
            "bodies": bodies,
            "rejected": self.rejected(),
            "fle": self.fle,
            "tre": self.tre,
            "plane": self.plane,
            "cross_check": self.cross_check,
            "truth_error": self.truth_error,
            **self.extra,
        }


def _jitter_fle_mm(bodies: list[MarkerBody]) -> float | None:
    """Per-frame FLE from the scatter of repeated measurements (None with one frame each)."""
    ss = sum(float(np.sum(d ** 2)) for b in bodies for d in b.frame_deviations)
    dof = sum(len(d) - 1 for b in bodies for d in b.frame_deviations)  # per axis
    if dof <= 0:
        return None
    return float(np.sqrt(ss / dof))  # E|dev|^2 summed over 3 axes = 3 sigma^2 = FLE^2


def _tre_report(contrib: list[tuple[BodyRegistration, np.ndarray]], fle_mm: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """RMS (M,) and mean (M,) predicted TRE, mm, of a chain: (registration, points in its body)."""
    cov = sum(b.covariance_camera(p, fle_mm) for b, p in contrib)
    rms = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    mean = np.array([expected_norm_mm(c) for c in cov])
    return rms, mean


def _averaged_fle(fle_frame_mm: float, spread_mm: float | None, n_frames: np.ndarray) -> dict:
    """FLE of the averaged markers (what the TRE uses) and the part of it averaging keeps.

    The residual-based FLE is scaled to one frame as if all error were jitter; the spread of
    the frames measures the jitter alone. What the averaged markers' error holds beyond the
    averaged jitter is a static error (tracker accuracy, marker mounting), which more frames
    do not reduce.
    """
    n = float(np.median(n_frames)) if len(n_frames) else 1.0
    averaged = float(fle_frame_mm) / np.sqrt(n)
    out = {"frames_per_marker": n, "averaged_mm": averaged, "static_mm": None}
    if spread_mm is not None and np.isfinite(spread_mm) and n > 1:
        out["static_mm"] = float(np.sqrt(max(averaged ** 2 - spread_mm ** 2 / n, 0.0)))
    return out


def phantom_points_from_path(waypoints_plane: np.ndarray, ct_from_plane: np.ndarray,
                             landmarks_lps: dict[str, np.ndarray]
                             ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Landmarks and waypoints of path.json in the phantom frame (== the plane frame).

    Returns ``({name: (3,)}, path (N, 3) with z = 0, ct_from_phantom (4, 4))``.
    """
    ct_from_phantom = np.asarray(ct_from_plane, dtype=float)
    phantom_from_ct = frames.invert(ct_from_phantom)
    targets = {str(k): frames.apply(phantom_from_ct, np.asarray(v, dtype=float))
               for k, v in landmarks_lps.items()}
    xy = np.asarray(waypoints_plane, dtype=float).reshape(-1, 2)
    path = np.column_stack([xy, np.zeros(len(xy))])
    return targets, path, ct_from_phantom


def register_bench(markers: MarkerSet, base_from_endo: np.ndarray, *, config: RegisterConfig,
                   targets_phantom: dict[str, np.ndarray] | None = None,
                   path_phantom: np.ndarray | None = None,
                   ct_from_phantom: np.ndarray | None = None,
                   base_from_flange: np.ndarray | None = None) -> BenchRegistration:
    """Register every body, compose the frame graph on the robot base, predict the errors.

    Parameters
    ----------
    markers
        Parsed ``markers.json`` (:func:`~ctendo_cli.registration.markers.parse_markers`).
    base_from_endo : (4, 4)
        The endoscope marker frame {O_E} in the robot base at ``markers.q_measured``.
    config
        :class:`RegisterConfig`.
    targets_phantom : {name: (3,)}, optional
        Points (phantom frame, mm) where the TRE is predicted; default the phantom origin.
    path_phantom : (N, 3), optional
        The planned path in the phantom frame (z = 0 on gamma_p): TRE along it and its
        distance from the C-arm image plane.
    ct_from_phantom : (4, 4), optional
        ``ct_from_plane`` of path.json; adds the ``ct`` frame to the graph.
    base_from_flange : (4, 4), optional
        Needed only for a cross-check body of frame ``flange``.
    """
    bodies = {f: register_body(b, config=config, fle_frame_mm=config.fle_mm)
              for f, b in markers.bodies.items()}
    cam = markers.camera_frame

    # FLE: given, or pooled from the residuals (each scaled by sqrt(frames) to one frame).
    scaled = [b.residuals_mm * np.sqrt(b.body.n_frames[b.kept]) for b in bodies.values()]
    fle_est, dof = estimate_fle_mm(scaled)
    fle_used = config.fle_mm if config.fle_mm is not None else fle_est
    if not np.isfinite(fle_used):
        fle_used = 0.0  # only 3-marker bodies: no redundancy to estimate FLE from
    fle = {"used_mm": float(fle_used), "source": "given" if config.fle_mm is not None else
           "estimated from residuals", "given_mm": config.fle_mm,
           "estimated_mm": fle_est if np.isfinite(fle_est) else None, "estimated_dof": dof,
           "from_frame_spread_mm": _jitter_fle_mm(list(markers.bodies.values())),
           "per": "one camera frame (RMS 3-D length); averaged markers: FLE / sqrt(frames)"}
    fle.update(_averaged_fle(fle_used, fle["from_frame_spread_mm"],
                             np.concatenate([b.n_frames for b in markers.bodies.values()])))

    c_from = {f: FrameTransform(cam, f, b.camera_from_body) for f, b in bodies.items()}
    base_endo = FrameTransform("base", "endo", np.asarray(base_from_endo, dtype=float))
    endo_phantom = c_from["endo"].inv() @ c_from["phantom"]
    phantom_carm = c_from["phantom"].inv() @ c_from["carm"]
    base_camera = base_endo @ c_from["endo"].inv()
    base_phantom = base_endo @ endo_phantom
    base_carm = base_phantom @ phantom_carm
    graph = FrameGraph([base_endo, endo_phantom, phantom_carm, base_camera, base_phantom,
                        base_carm])
    if ct_from_phantom is not None:
        graph.add(FrameTransform("ct", "phantom", np.asarray(ct_from_phantom, dtype=float)))

    # Predicted TRE of the composed transforms at the targets and along the path.
    targets = dict(targets_phantom) if targets_phantom else {"phantom_origin": np.zeros(3)}
    names = list(targets)
    pts = np.array([targets[n] for n in names], dtype=float).reshape(-1, 3)
    if path_phantom is not None:
        pts = np.vstack([pts, np.asarray(path_phantom, dtype=float).reshape(-1, 3)])
    endo_pts = frames.apply(endo_phantom.matrix, pts)
    carm_pts = frames.apply(frames.invert(phantom_carm.matrix), pts)
    chains = {
        "base_from_phantom": [(bodies["phantom"], pts), (bodies["endo"], endo_pts)],
        "phantom_from_carm": [(bodies["carm"], carm_pts), (bodies["phantom"], pts)],
        "base_from_carm": [(bodies["carm"], carm_pts), (bodies["phantom"], pts),
                           (bodies["endo"], endo_pts)],
    }
    tre: dict[str, Any] = {"fle_mm": float(fle_used), "frame_of_points": "phantom",
                           "statistic": "rms_mm: sqrt(E|error|^2) (FWM); mean_mm: E|error|"}
    for chain_name, contrib in chains.items():
        rms, mean = _tre_report(contrib, fle_used)
        entry: dict[str, Any] = {"targets": {
            n: {"point_phantom_mm": pts[k], "rms_mm": float(rms[k]), "mean_mm": float(mean[k])}
            for k, n in enumerate(names)}}
        if path_phantom is not None:
            rp, mp = rms[len(names):], mean[len(names):]
            entry["path"] = {"n_points": int(len(rp)), "max_rms_mm": float(rp.max()),
                             "mean_rms_mm": float(rp.mean()), "max_mean_mm": float(mp.max())}
        tre[chain_name] = entry

    # C-arm image plane (through the isocentre, normal = carm z) against gamma_p (phantom z = 0).
    z_carm = phantom_carm.matrix[:3, 2]
    plane: dict[str, Any] = {
        "image_plane_angle_deg": float(np.degrees(np.arccos(min(1.0, abs(z_carm[2]))))),
        "note": "angle between the C-arm image plane (isocentre plane, normal carm z) and gamma_p "
                "(phantom z = 0); distances are |z| in the C-arm frame",
    }
    if path_phantom is not None:
        dz = np.abs(carm_pts[len(names):, 2])
        plane["path_to_image_plane_mm"] = {"max": float(dz.max()), "mean": float(dz.mean())}
    plane["targets_to_image_plane_mm"] = {n: float(abs(carm_pts[k, 2])) for k, n in enumerate(names)}

    cross = _cross_check(bodies, base_camera.matrix, base_from_flange, fle_used)
    truth_error = _truth_error(graph, markers.truth)
    extra = {"camera_frame": cam, "q_measured": markers.q_measured,
             "warnings": _warnings(bodies, fle, cross)}
    return BenchRegistration(graph, bodies, fle, tre, plane, cross, truth_error, extra)


def _warnings(bodies: dict[str, BodyRegistration], fle: dict[str, Any],
              cross: dict[str, Any] | None, *, factor: float = 3.0) -> list[str]:
    """Findings a user should act on: ambiguous drops, FRE or cross-check far above prediction."""
    out = []
    for frame, b in bodies.items():
        for r in b.rejected:
            if r.ambiguous:
                out.append(f"{frame}: dropping {b.body.ids[r.index]} was ambiguous (another marker "
                           "explains the data almost as well); add markers or re-measure")
        fle_eff = float(np.sqrt(np.mean(b.fle_eff_mm(fle["used_mm"]) ** 2)))
        expected = expected_fre_rms_mm(len(b.kept), fle_eff)
        if expected > 0 and b.fre_rms_mm > factor * expected:
            out.append(f"{frame}: FRE {b.fre_rms_mm:.3f} mm is {b.fre_rms_mm / expected:.1f} x what "
                       f"FLE {fle['used_mm']:.3f} mm predicts; check the body model and marker ids")
    if fle["source"] != "given" and fle["estimated_dof"] < 12:
        out.append(f"FLE estimated from only {fle['estimated_dof']} degrees of freedom; give "
                   "--fle-mm for a reliable TRE prediction")
    if cross and "expected_rms_at_markers_mm" in cross and \
            cross["rms_at_markers_mm"] > factor * cross["expected_rms_at_markers_mm"]:
        out.append(f"cross-check: base_from_camera from the {cross['frame']} target differs by "
                   f"{cross['rms_at_markers_mm']:.2f} mm at its markers, "
                   f"{cross['rms_at_markers_mm'] / cross['expected_rms_at_markers_mm']:.1f} x the "
                   "expected; check q_measured, the kinematics or the target's model")
    return out


def _cross_check(bodies: dict[str, BodyRegistration], base_from_camera: np.ndarray,
                 base_from_flange: np.ndarray | None, fle_mm: float) -> dict[str, Any] | None:
    """Compare base_from_camera via the endoscope with the one from a base/flange target."""
    for frame in ("base", "flange"):
        if frame not in bodies:
            continue
        b = bodies[frame]
        if frame == "base":
            base_from_body = np.eye(4)
        elif base_from_flange is None:
            return {"body": b.body.name, "frame": frame, "skipped": "no base_from_flange"}
        else:
            base_from_body = np.asarray(base_from_flange, dtype=float)
        direct = base_from_body @ frames.invert(b.camera_from_body)
        rot, tr = transform_error(direct, base_from_camera)
        pts = b.body.body_mm[b.kept]
        via_direct = frames.apply(direct @ b.camera_from_body, pts)
        via_endo = frames.apply(base_from_camera @ b.camera_from_body, pts)
        # Expected discrepancy: both registrations' errors at the cross-check markers.
        endo = bodies["endo"]
        in_endo = frames.apply(frames.invert(endo.camera_from_body) @ b.camera_from_body, pts)
        cov = (endo.covariance_camera(in_endo, fle_mm) + b.covariance_camera(pts, fle_mm))
        expected = float(np.sqrt(np.mean(np.trace(cov, axis1=1, axis2=2))))
        return {"body": b.body.name, "frame": frame, "base_from_camera_direct": direct,
                "rotation_deg": float(np.degrees(rot)), "translation_mm": tr,
                "rms_at_markers_mm": float(np.sqrt(np.mean(np.sum((via_direct - via_endo) ** 2,
                                                                  axis=1)))),
                "expected_rms_at_markers_mm": expected}
    return None


def _truth_error(graph: FrameGraph, truth: dict[str, Any] | None) -> dict[str, Any] | None:
    """Rotation (rad, deg) and translation (mm) error of each core transform against the truth."""
    if not truth or "transforms" not in truth:
        return None
    true_graph = FrameGraph.from_payload(truth)
    out = {}
    for to, frm in CORE_TRANSFORMS:
        try:
            T_true = true_graph.get(to, frm)
        except CtendoError:  # a truth section without this frame: nothing to compare
            continue
        rot, tr = transform_error(graph.get(to, frm), T_true)
        out[f"{to}_from_{frm}"] = {"rotation_rad": rot, "rotation_deg": float(np.degrees(rot)),
                                   "translation_mm": tr}
    return out
