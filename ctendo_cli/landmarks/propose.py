"""``propose_landmarks``: nostril, ostium and target from a segmented cavity (``ctendo landmarks``).

The nostril comes from where the cavity opens at the skin (:mod:`.nostril`), the ostium and
the sinus from the widest route from it (:mod:`.sinus`), the target from one of two rules
on the plane through the nostril and the ostium's canal (:mod:`.target`): ``depth``
(default, ``target_depth_mm`` beyond the ostium, where the paper's target lies) or
``clearance`` (the sinus's widest point). Each point has a *confidence*: a score in [0, 1] of how far
the finding is beyond the limit of its rule (1 at twice the limit or more), not a calibrated
probability; the description of each point says what it rests on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.landmarks.config import LandmarksConfig
from ctendo_cli.landmarks.nostril import choose_opening, lateral_sign, nostril_point
from ctendo_cli.landmarks.route import RouteTree
from ctendo_cli.landmarks.sinus import candidates, find_sinus, to_lps
from ctendo_cli.landmarks.target import canal_axis, choose_target
from ctendo_cli.segmentation.sdf import SignedDistanceField

LABELS = ("nostril", "ostium", "target")


@dataclass
class LandmarkProposal:
    """Proposed landmarks (CT-LPS mm) with what they rest on."""

    points_lps: dict[str, np.ndarray]
    confidence: dict[str, float]
    clearance_mm: dict[str, float]
    descriptions: dict[str, str]
    ostium_diameter_mm: float
    route_lps: np.ndarray            # (N, 3) the widest route, nostril -> sinus centre
    info: dict[str, Any] = field(default_factory=dict)


def _score(value: float, limit: float) -> float:
    """0 at ``limit``, 1 at twice it or more (see the module docstring)."""
    return float(np.clip(value / limit - 1.0, 0.0, 1.0)) if limit > 0 else 1.0


def _voxel(ijk_to_lps: np.ndarray, p_lps: np.ndarray, shape: tuple[int, ...]) -> tuple[int, int, int] | None:
    """The voxel (k, j, i) nearest ``p_lps`` (3,), or None outside the grid."""
    kji = np.rint(frames.apply(np.linalg.inv(ijk_to_lps), p_lps[None])[0][::-1]).astype(int)
    if np.any(kji < 0) or np.any(kji >= shape):
        return None
    return tuple(int(v) for v in kji)  # type: ignore[return-value]


def propose_landmarks(sdf_mm: np.ndarray, ijk_to_lps: np.ndarray, openings: list[dict[str, Any]], *,
                      config: LandmarksConfig, required_clearance_mm: float) -> LandmarkProposal:
    """Propose the nostril, the ostium and the target on one side of a cavity.

    Parameters
    ----------
    sdf_mm : (K, J, I)
        Signed distance to the cavity wall, mm, + inside (``cavity.npz``).
    ijk_to_lps : (4, 4)
        The grid's voxel index (i, j, k) to CT-LPS mm.
    openings : list of dict
        The cavity's openings at the skin (``cavity.npz`` meta ``openings``, from segment-ct).
    config : LandmarksConfig
    required_clearance_mm : float
        What the scope needs around it (d_o + scope radius): an ostium narrower is an error.

    Raises
    ------
    CtendoError
        With the reason: no nostril, no sinus on that side (not connected, none there), an
        ostium narrower than the scope.
    """
    t0 = time.perf_counter()
    M = np.asarray(ijk_to_lps, float)
    sdf = np.asarray(sdf_mm, np.float32)
    spacing_kji = np.linalg.norm(M[:3, :3], axis=0)[::-1]
    sdf_field = SignedDistanceField(sdf, M)
    side = config.side

    opening = choose_opening(openings, side, min_area_mm2=config.min_nostril_area_mm2)
    # the opening's own voxels lie on the cut at the skin (no clearance): the route starts a
    # little inside, and the nostril is found along it, so it keeps to the middle of the
    # vestibule however the skin around the opening is tilted
    entry = nostril_point(opening, config.entry_mm)
    start = _voxel(M, entry, sdf.shape)
    if start is None or sdf[start] < config.route_floor_mm:
        raise CtendoError(f"the {side} nostril's opening leads into no passage: "
                          f"{config.entry_mm:g} mm inside it the clearance is below "
                          f"{config.route_floor_mm:g} mm")
    nostril_guess = nostril_point(opening, config.nostril_depth_mm)
    peaks, other_side = candidates(sdf, M, spacing_kji, nostril_guess, lateral_sign(side), config)
    where = f"lateral to the {side} nostril"
    if not peaks:
        hint = "; there is one on the other side (--side)" if other_side else ""
        raise CtendoError(f"no maxillary sinus on the {side} side: no air chamber with "
                          f"{config.sinus_min_clearance_mm:g} mm clearance {where} is connected to "
                          "the nasal passage (a blocked ostium, a sinus filled with fluid or "
                          f"tissue, or no sinus on this side){hint}")
    tree = RouteTree(sdf, spacing_kji, start, peaks, floor_mm=config.route_floor_mm,
                     power=config.route_power)
    sinus, rejected = find_sinus(tree, sdf > 0, M, spacing_kji, peaks, config)
    if sinus is None:
        why = "; ".join(f"the chamber at ({', '.join(f'{v:.0f}' for v in r.peak_lps)}) with "
                        f"{r.clearance_mm:.1f} mm clearance: {r.reason}" for r in rejected)
        raise CtendoError(f"no maxillary sinus found beyond an ostium {where}: {why}")
    # the nostril: nostril_depth_mm inside the opening, along the route
    from_entry = sinus.arc_mm[-1] - sinus.arc_mm          # arc length from the entry
    deep = np.nonzero(from_entry >= config.nostril_depth_mm - config.entry_mm)[0]
    i_n = int(deep[-1]) if len(deep) else 0
    nostril = to_lps(M, sinus.route_kji[i_n][None])[0]
    c_nostril = float(sdf_field.distance(nostril)[0])
    if c_nostril < required_clearance_mm:
        raise CtendoError(f"the {side} nostril, {config.nostril_depth_mm:g} mm inside its opening, "
                          f"has {c_nostril:.1f} mm clearance, below the scope's "
                          f"{required_clearance_mm:.1f} mm (a narrow vestibule: place it by hand)")
    diameter = 2.0 * sinus.ostium_clearance_mm
    if sinus.ostium_clearance_mm < required_clearance_mm:
        raise CtendoError(f"the ostium of the {side} sinus is {diameter:.1f} mm across at its "
                          f"narrowest, at ({', '.join(f'{v:.1f}' for v in sinus.ostium_lps)}) LPS: "
                          f"narrower than the {2 * required_clearance_mm:.1f} mm the scope needs "
                          "(its diameter plus d_o on each side)")
    axis = canal_axis(sinus, M, config.canal_span_mm)
    target = choose_target(sinus, sdf_field, nostril, axis, rule=config.target_rule,
                           depth_mm=config.target_depth_mm,
                           min_clearance_mm=config.target_min_clearance_mm,
                           reach_mm=config.target_reach_mm)
    c_target = float(sdf_field.distance(target)[0])

    points = {"nostril": nostril, "ostium": sinus.ostium_lps, "target": target}
    clear = {"nostril": c_nostril, "ostium": sinus.ostium_clearance_mm, "target": c_target}
    # how sure each identification is (see the module docstring); the margins for the scope
    # are the clearances, reported beside
    conf = {
        "nostril": _score(float(opening["area_mm2"]), config.min_nostril_area_mm2),
        "ostium": min(_score(sinus.peak_clearance_mm / sinus.ostium_clearance_mm, config.chamber_ratio),
                      _score(sinus.chamber_ml, config.sinus_min_ml)),
        "target": _score(c_target, config.target_min_clearance_mm),
    }
    rule = ("the sinus's widest point on gamma_p" if config.target_rule == "clearance" else
            f"{np.linalg.norm(target - sinus.ostium_lps):.1f} mm beyond the ostium, near its "
            "canal's axis, on gamma_p")
    desc = {
        "nostril": (f"ctendo landmarks: {config.nostril_depth_mm:g} mm inside the {side} nostril "
                    f"(opening {float(opening['area_mm2']):.0f} mm^2), clearance {c_nostril:.1f} mm; "
                    f"confidence {conf['nostril']:.2f}"),
        "ostium": (f"ctendo landmarks: neck of the widest route into the {side} maxillary sinus, "
                   f"diameter {diameter:.1f} mm, sinus {sinus.chamber_ml:.1f} mL beyond it; "
                   f"confidence {conf['ostium']:.2f}"),
        "target": (f"ctendo landmarks: {rule} (rule {config.target_rule}), clearance "
                   f"{c_target:.1f} mm; confidence {conf['target']:.2f}"),
    }
    route_lps = to_lps(M, sinus.route_kji[::-1])
    info = {"side": side, "target_rule": config.target_rule, "n_openings": len(openings),
            "nostril_opening": opening, "sinus_peak_lps": to_lps(M, sinus.route_kji[0][None])[0].tolist(),
            "sinus_peak_clearance_mm": sinus.peak_clearance_mm, "sinus_chamber_ml": sinus.chamber_ml,
            "route_length_mm": float(sinus.arc_mm[-1]),
            "rejected_candidates": [{"peak_lps": r.peak_lps.tolist(), "clearance_mm": r.clearance_mm,
                                     "reason": r.reason} for r in rejected],
            "time_s": time.perf_counter() - t0}
    return LandmarkProposal(points, conf, clear, desc, diameter, route_lps, info)
