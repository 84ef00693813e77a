"""The maxillary sinus and its ostium, found on the widest route from the nostril.

1. **Candidates**: local maxima of the clearance of at least ``sinus_min_clearance_mm``,
   lying at least ``sinus_lateral_mm`` lateral to the nostril on the chosen side (a maxillary
   sinus is lateral to its nasal passage), largest first.
2. **Neck**: the widest route from the nostril to a candidate, walked back from the
   candidate: the first narrowing the clearance recovers from (:func:`.route.first_neck`).
   The ostium is the middle of the neck's flat stretch (the middle of a canal through the
   wall), its diameter twice the clearance there.
3. **Chamber**: the air beyond the neck (the component of the cavity, cut by a ball at the
   ostium, that holds the candidate). A sinus is a candidate whose clearance is at least
   ``chamber_ratio`` times the neck's and whose chamber holds ``sinus_min_ml``; the first
   such candidate is taken.

Shapes: grids (K, J, I), voxel indices (k, j, i); points CT-LPS mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ctendo_cli import frames
from ctendo_cli.landmarks.config import LandmarksConfig
from ctendo_cli.landmarks.route import RouteTree, arc_mm, first_neck


@dataclass
class Sinus:
    """One sinus found: the route peak -> nostril (index 0 at the sinus's clearance peak)."""

    route_kji: np.ndarray       # (N, 3) int, from the sinus peak back to the nostril
    profile_mm: np.ndarray      # (N,) clearance along it
    arc_mm: np.ndarray          # (N,) arc length from the peak
    neck: tuple[int, int, int]  # (i_min, i_lo, i_hi) on the route
    ostium_lps: np.ndarray      # (3,)
    ostium_clearance_mm: float
    peak_clearance_mm: float
    chamber_ml: float
    chamber: np.ndarray         # (K, J, I) bool: the air beyond the neck


@dataclass
class Rejected:
    """Why one candidate is not the sinus (for the error message when none is)."""

    peak_lps: np.ndarray
    clearance_mm: float
    reason: str


def to_lps(ijk_to_lps: np.ndarray, kji: np.ndarray) -> np.ndarray:
    """(N, 3) CT-LPS mm of voxel indices (N, 3) (k, j, i)."""
    return frames.apply(ijk_to_lps, np.asarray(kji, float).reshape(-1, 3)[:, ::-1])


def candidates(sdf_mm: np.ndarray, ijk_to_lps: np.ndarray, spacing_kji: np.ndarray,
               nostril_lps: np.ndarray, lateral_sign: float, config: LandmarksConfig
               ) -> tuple[list[tuple[int, int, int]], bool]:
    """Candidate sinus centres (k, j, i), largest clearance first, and whether a clearance
    peak of sinus size lies on the other side (for the message when none is on this one)."""
    r = config.sinus_min_clearance_mm
    size = np.maximum(2 * np.rint(r / spacing_kji).astype(int) + 1, 3)
    peaks = (sdf_mm >= r) & (sdf_mm == ndimage.maximum_filter(sdf_mm, size=tuple(size)))
    kji = np.argwhere(peaks)
    if len(kji) == 0:
        return [], False
    lps = to_lps(ijk_to_lps, kji)
    lateral = lateral_sign * (lps[:, 0] - nostril_lps[0])
    on_side = lateral >= config.sinus_lateral_mm
    other_side = bool(np.any(lateral <= -config.sinus_lateral_mm))
    kji, lps = kji[on_side], lps[on_side]
    order = np.argsort(-sdf_mm[tuple(kji.T)], kind="stable")
    chosen: list[tuple[int, int, int]] = []
    chosen_lps: list[np.ndarray] = []
    for i in order:  # plateaus and twin peaks closer than r: one candidate
        if all(np.linalg.norm(lps[i] - q) >= r for q in chosen_lps):
            chosen.append(tuple(int(v) for v in kji[i]))
            chosen_lps.append(lps[i])
        if len(chosen) == config.max_candidates:
            break
    return chosen, other_side


def chamber(mask: np.ndarray, spacing_kji: np.ndarray, ostium_kji: np.ndarray, radius_mm: float,
            peak_kji: tuple[int, int, int]) -> tuple[float, np.ndarray]:
    """``(volume mL, (K, J, I) bool)`` of the air beyond a neck: the component of ``mask``
    less a ball of ``radius_mm`` at ``ostium_kji`` (float k, j, i) that holds ``peak_kji``."""
    kk, jj, ii = np.indices(mask.shape, sparse=True)
    d2 = (((kk - ostium_kji[0]) * spacing_kji[0]) ** 2 + ((jj - ostium_kji[1]) * spacing_kji[1]) ** 2
          + ((ii - ostium_kji[2]) * spacing_kji[2]) ** 2)
    lab, _ = ndimage.label(mask & (d2 > radius_mm ** 2))
    comp = lab[peak_kji]
    inside = lab == comp if comp else np.zeros(mask.shape, bool)
    return float(np.count_nonzero(inside)) * float(np.prod(spacing_kji)) / 1000.0, inside


def find_sinus(tree: RouteTree, mask: np.ndarray, ijk_to_lps: np.ndarray, spacing_kji: np.ndarray,
               peaks: list[tuple[int, int, int]], config: LandmarksConfig
               ) -> tuple[Sinus | None, list[Rejected]]:
    """The first candidate of ``peaks`` that is a sinus beyond a neck (see the module doc)."""
    rejected: list[Rejected] = []
    for peak in peaks:
        peak_lps = to_lps(ijk_to_lps, np.array([peak]))[0]
        c_peak = float(tree.sdf[peak])
        if not tree.reachable(peak):
            rejected.append(Rejected(peak_lps, c_peak, "no route from the nostril"))
            continue
        route = tree.route(peak)[::-1]
        profile = tree.sdf[tuple(route.T)]
        neck = first_neck(profile, recovery_mm=config.neck_recovery_mm, flat_mm=config.neck_flat_mm)
        if neck is None:
            rejected.append(Rejected(peak_lps, c_peak, "no narrowing between it and the nostril"))
            continue
        i_min, lo, hi = neck
        c_neck = float(profile[i_min])
        if c_peak < config.chamber_ratio * c_neck:
            rejected.append(Rejected(peak_lps, c_peak, f"its neck ({c_neck:.1f} mm clearance) is "
                                     "not narrow against it"))
            continue
        ostium_kji = route[lo:hi + 1].mean(axis=0)
        vol, beyond = chamber(mask, spacing_kji, ostium_kji, c_neck + config.neck_recovery_mm, peak)
        if vol < config.sinus_min_ml:
            rejected.append(Rejected(peak_lps, c_peak, f"the chamber beyond its neck holds "
                                     f"{vol:.1f} mL"))
            continue
        ostium_lps = to_lps(ijk_to_lps, ostium_kji[None])[0]
        return Sinus(route, profile, arc_mm(route, spacing_kji), neck, ostium_lps, c_neck, c_peak,
                     vol, beyond), rejected
    return None, rejected
