"""Monte-Carlo check of the registration: redraw the camera noise, re-register, measure true errors.

Used by ``tests/registration`` and ``benchmarks/bench_register.py`` to compare the predicted
TRE/FRE of :mod:`ctendo_cli.registration.bench` with what the estimator actually does.
Pure numpy; about 1 ms per draw for the default bench.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ctendo_cli import frames
from ctendo_cli.registration.bench import register_body
from ctendo_cli.registration.config import RegisterConfig
from ctendo_cli.registration.markers import MarkerSet
from ctendo_cli.registration.tre import estimate_fle_mm


@dataclass(frozen=True)
class MonteCarloResult:
    """Per-draw outcomes (D draws, M points).

    Attributes
    ----------
    tre_base_from_phantom_mm : (D, M)
        ``|est base_from_phantom @ r - true base_from_phantom @ r|`` at the points.
    tre_phantom_from_carm_mm : (D, M)
        The same for phantom_from_carm at the points expressed in the C-arm frame.
    fre_rms_mm : {frame: (D,)}
    rejected : {frame: list of lists of ids}
    fle_estimate_mm : (D,)
    """

    tre_base_from_phantom_mm: np.ndarray
    tre_phantom_from_carm_mm: np.ndarray
    fre_rms_mm: dict[str, np.ndarray]
    rejected: dict[str, list[list[str]]]
    fle_estimate_mm: np.ndarray


def monte_carlo(truth: MarkerSet, base_from_endo: np.ndarray, *, base_from_phantom: np.ndarray,
                phantom_from_carm: np.ndarray, points_phantom: np.ndarray,
                config: RegisterConfig, fle_mm: float, n_draws: int, seed: int,
                outliers: dict[tuple[str, str], float] | None = None) -> MonteCarloResult:
    """Re-register ``n_draws`` noisy copies of noise-free measurements ``truth``.

    Parameters
    ----------
    truth
        A :class:`MarkerSet` whose ``measured_mm`` are the exact camera-frame positions.
    base_from_endo, base_from_phantom, phantom_from_carm : (4, 4)
        Kinematic pose used by the estimator, and the true transforms to compare with.
    points_phantom : (M, 3)
        Where the errors are measured, phantom frame, mm.
    config
        Registration settings (outlier rejection, given FLE for its threshold).
    fle_mm
        Noise of one measurement (RMS 3-D length), mm.
    n_draws, seed
    outliers
        ``{(frame, id): mm}``: displace these markers by ``mm`` in a fresh random direction
        each draw.
    """
    rng = np.random.default_rng(seed)
    sigma = fle_mm / np.sqrt(3.0)
    pts = np.asarray(points_phantom, dtype=float).reshape(-1, 3)
    true_base = frames.apply(base_from_phantom, pts)
    carm_pts = frames.apply(frames.invert(phantom_from_carm), pts)
    outliers = outliers or {}
    out_idx = {f: [(b.ids.index(i), mm) for (ff, i), mm in outliers.items() if ff == f]
               for f, b in truth.bodies.items()}
    tre_bp = np.empty((n_draws, len(pts)))
    tre_pc = np.empty((n_draws, len(pts)))
    fre = {f: np.empty(n_draws) for f in truth.bodies}
    rejected: dict[str, list[list[str]]] = {f: [] for f in truth.bodies}
    fle_est = np.empty(n_draws)
    for d in range(n_draws):
        cam_from = {}
        residuals = []
        for f, body in truth.bodies.items():
            n_fr = body.n_frames[:, None]
            meas = body.measured_mm + rng.normal(scale=sigma, size=body.measured_mm.shape) / np.sqrt(n_fr)
            for k, mm in out_idx[f]:
                v = rng.normal(size=3)
                meas[k] += mm * v / np.linalg.norm(v)
            reg = register_body(replace(body, measured_mm=meas), config=config,
                                fle_frame_mm=config.fle_mm)
            cam_from[f] = reg.camera_from_body
            fre[f][d] = reg.fre_rms_mm
            rejected[f].append([body.ids[r.index] for r in reg.rejected])
            residuals.append(reg.residuals_mm * np.sqrt(body.n_frames[reg.kept]))
        endo_from_phantom = frames.invert(cam_from["endo"]) @ cam_from["phantom"]
        est_bp = base_from_endo @ endo_from_phantom
        est_pc = frames.invert(cam_from["phantom"]) @ cam_from["carm"]
        tre_bp[d] = np.linalg.norm(frames.apply(est_bp, pts) - true_base, axis=1)
        tre_pc[d] = np.linalg.norm(frames.apply(est_pc, carm_pts) - pts, axis=1)
        fle_est[d] = estimate_fle_mm(residuals)[0]
    return MonteCarloResult(tre_bp, tre_pc, fre, rejected, fle_est)


def without_markers(markers: MarkerSet, drop: set[tuple[str, str]]) -> MarkerSet:
    """A copy of ``markers`` without the markers ``{(frame, id)}`` (the ideal after a drop)."""
    bodies = {}
    for f, b in markers.bodies.items():
        keep = [k for k, i in enumerate(b.ids) if (f, i) not in drop]
        bodies[f] = replace(b, ids=[b.ids[k] for k in keep], body_mm=b.body_mm[keep],
                            measured_mm=b.measured_mm[keep], n_frames=b.n_frames[keep],
                            spread_mm=b.spread_mm[keep], weights=b.weights[keep],
                            frame_deviations=[b.frame_deviations[k] for k in keep])
    return replace(markers, bodies=bodies)
