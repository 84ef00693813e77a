"""``plan_path``: nostril -> ostium -> target on the plane gamma_p (paper, Path Planning).

Steps:

1. gamma_p through the three landmarks (error if collinear or too close);
2. clearance of the plane sampled from the 3-D signed distance field (:mod:`.plane`);
3. landmark checks: each must keep ``required + margin`` clearance (an error names it, its
   clearance and the nearest valid point), and the free space must connect them (an error
   names the segment that is cut, e.g. a blocked ostium);
4. two OMPL queries, nostril -> ostium and ostium -> target (the path passes through the
   ostium), with the time budget split by straight-line length;
5. post-processing that stays valid: shortcutting, smoothing (corners rounded, the ostium
   point may move by ``ostium_tolerance_mm``), resampling at ``step_mm`` of arc length;
6. the 3-D check: every waypoint and every segment between waypoints, sampled every
   ``check_step_mm``, has clearance >= d_o + scope radius on the 3-D field; curvature at
   each waypoint, flagged where it exceeds what the flexible section bends.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import Field
from scipy import ndimage

from ctendo_cli.config import StrictModel
from ctendo_cli.errors import CtendoError
from ctendo_cli.planning.ompl_plan import PlaneSpace, seed_ompl
from ctendo_cli.planning.path_io import PlannedPath
from ctendo_cli.planning.plane import (PlaneClearance, lps_to_plane, make_plane_frame,
                                       nearest_valid_point, plane_to_lps, sample_plane_clearance)
from ctendo_cli.planning.postprocess import curvature, polyline_length, relax, resample, shortcut
from ctendo_cli.planning.validity import PlaneValidity, dense_clearance_3d, densify
from ctendo_cli.segmentation.sdf import SignedDistanceField

PlannerName = Literal["rrt", "rrtconnect", "rrtstar", "informedrrtstar", "bitstar"]
SEGMENTS = (("nostril", "ostium"), ("ostium", "target"))


class PlanConfig(StrictModel):
    """Planning settings (``configs/plan.toml``); lengths mm, times s."""

    nostril_label: str = "nostril"
    ostium_label: str = "ostium"
    target_label: str = "target"
    planner: PlannerName = "rrtconnect"
    time_budget_s: float = Field(0.5, gt=0.0)
    max_iterations: int = Field(1000, ge=1)
    step_mm: float = Field(1.0, gt=0.0)
    d_o_mm: float | None = Field(None, ge=0.0)
    scope_radius_mm: float | None = Field(None, gt=0.0)
    max_curvature_per_mm: float | None = Field(None, gt=0.0)
    margin_mm: float = Field(0.5, gt=0.0)
    image_spacing_mm: float = Field(0.2, gt=0.0, le=1.0)
    range_mm: float = Field(0.0, ge=0.0)
    goal_bias: float = Field(0.05, ge=0.0, le=1.0)
    ostium_tolerance_mm: float = Field(1.0, ge=0.0)
    min_separation_mm: float = Field(3.0, gt=0.0)
    min_offset_mm: float = Field(2.0, gt=0.0)
    shortcut: bool = True
    smooth_iterations: int = Field(60, ge=0)
    smooth_rounds: int = Field(2, ge=1, le=5)
    smooth_weight: float = Field(0.4, gt=0.0, le=0.5)
    smooth_spacing_mm: float = Field(0.5, gt=0.0)
    check_step_mm: float = Field(0.02, gt=0.0)


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in p) + ")"


def select_landmarks(labelled_lps: dict[str, np.ndarray], config: PlanConfig,
                     source=None) -> dict[str, np.ndarray]:
    """{nostril, ostium, target} -> (3,) LPS from a file's labelled points (configurable labels)."""
    out = {}
    for role, label in (("nostril", config.nostril_label), ("ostium", config.ostium_label),
                        ("target", config.target_label)):
        if label not in labelled_lps:
            have = ", ".join(repr(k) for k in labelled_lps) or "none"
            raise CtendoError(f"no landmark labelled {label!r} ({role}); the file has {have}",
                              source)
        out[role] = np.asarray(labelled_lps[label], dtype=float).reshape(3)
    return out


def _check_landmarks(sdf: SignedDistanceField, image: PlaneClearance, validity: PlaneValidity,
                     lm: dict[str, np.ndarray], lm_xy: dict[str, np.ndarray], labels: dict,
                     required_text: str, source) -> None:
    for role in ("nostril", "ostium", "target"):
        d3 = float(sdf.distance(lm[role])[0])
        d2 = float(image(lm_xy[role])[0])
        d = min(d3, d2)
        if d >= validity.threshold_mm:
            continue
        if d3 > 0:
            where = "too close to the cavity wall"
        elif role == "ostium":
            where = "not in open air: the ostium is closed there (blocked ostium?) or the point is in its wall"
        else:
            where = ("outside the air cavity (in tissue or bone"
                     + (", or outside the sinus)" if role == "target" else ")"))
        near = nearest_valid_point(image, lm_xy[role], validity.threshold_mm)
        if near is None:
            hint = "no point of the plane gamma_p has that clearance"
        else:
            near_lps = plane_to_lps(image.ct_from_plane, near)[0]
            hint = (f"nearest valid point on the plane: LPS {_fmt(near_lps)} "
                    f"({np.linalg.norm(near - lm_xy[role]):.1f} mm away)")
        raise CtendoError(f"landmark {labels[role]!r} ({role}) at LPS {_fmt(lm[role])} is {where}:"
                          f" clearance {d3:.2f} mm, the path needs >= {required_text}; {hint}",
                          source)


def _check_connected(image: PlaneClearance, validity: PlaneValidity,
                     lm_xy: dict[str, np.ndarray], required_text: str, source) -> None:
    free = image.values >= validity.threshold_mm
    comp, _ = ndimage.label(free, structure=np.ones((3, 3), bool))

    def component(xy: np.ndarray) -> int:
        f = (xy - image.low) / image.spacing_mm
        i0, j0 = int(np.floor(f[0])), int(np.floor(f[1]))
        labs = [comp[j, i] for j in (j0, j0 + 1) for i in (i0, i0 + 1)
                if 0 <= j < comp.shape[0] and 0 <= i < comp.shape[1] and comp[j, i] > 0]
        return max(set(labs), key=labs.count) if labs else 0

    for a, b in SEGMENTS:
        if component(lm_xy[a]) != component(lm_xy[b]):
            raise CtendoError(f"segment {a}->{b}: no collision-free path exists on the plane "
                              f"gamma_p: the free space (clearance >= {required_text}) around the "
                              f"{a} does not reach the {b} (blocked ostium or passage?)", source)


def _budgets(lm_xy: dict[str, np.ndarray], total_s: float) -> list[float]:
    lengths = np.array([np.linalg.norm(lm_xy[b] - lm_xy[a]) for a, b in SEGMENTS])
    share = np.maximum(lengths / lengths.sum(), 0.25)
    return list(total_s * share / share.sum())


def plan_path(sdf: SignedDistanceField, landmarks_lps: dict[str, np.ndarray], *,
              config: PlanConfig, d_o_mm: float, scope_radius_mm: float,
              max_curvature_per_mm: float = float("nan"), seed: int = 0,
              source=None) -> PlannedPath:
    """Plan nostril -> ostium -> target on gamma_p through the cavity of ``sdf``.

    Parameters
    ----------
    sdf : signed distance field of the usable air cavity (CT-LPS mm, + inside).
    landmarks_lps : {"nostril", "ostium", "target"} -> (3,) CT-LPS mm (see
        :func:`select_landmarks` for files with other labels).
    config : planning settings; ``config.d_o_mm`` / ``scope_radius_mm`` are ignored here
        (the caller resolves them into ``d_o_mm`` and ``scope_radius_mm``).
    d_o_mm, scope_radius_mm : the path keeps clearance >= d_o_mm + scope_radius_mm.
    max_curvature_per_mm : bend limit of the flexible section, for the curvature flags.
    seed : OMPL seed; the same seed gives the same path.
    source : file named in error messages (the landmarks file).

    Raises
    ------
    CtendoError
        Degenerate landmarks, a landmark without clearance (named, with the nearest valid
        point), landmarks not connected by free space, or no path within the time budget
        (naming the segment).
    """
    t_start = time.perf_counter()
    labels = {"nostril": config.nostril_label, "ostium": config.ostium_label,
              "target": config.target_label}
    lm = {k: np.asarray(landmarks_lps[k], dtype=float).reshape(3) for k in labels}
    ct_from_plane = make_plane_frame(lm, min_separation_mm=config.min_separation_mm,
                                     min_offset_mm=config.min_offset_mm, source=source)
    lm_xy = {k: lps_to_plane(ct_from_plane, v)[0] for k, v in lm.items()}
    required = float(d_o_mm + scope_radius_mm)
    required_text = (f"{required + config.margin_mm:.2f} mm (d_o {d_o_mm:g} + scope radius "
                     f"{scope_radius_mm:g} + planning margin {config.margin_mm:g})")

    t0 = time.perf_counter()
    image = sample_plane_clearance(sdf, ct_from_plane, np.array(list(lm_xy.values())),
                                   spacing_mm=config.image_spacing_mm,
                                   keep_above_mm=required + config.margin_mm)
    validity = PlaneValidity(image, required, margin_mm=config.margin_mm)
    image_s = time.perf_counter() - t0
    _check_landmarks(sdf, image, validity, lm, lm_xy, labels, required_text, source)
    _check_connected(image, validity, lm_xy, required_text, source)

    # -- planning: two queries through the ostium
    t0 = time.perf_counter()
    seed_ompl(seed)
    space = PlaneSpace(validity)
    raw, seg_info = [], []
    for (a, b), budget in zip(SEGMENTS, _budgets(lm_xy, config.time_budget_s)):
        r = space.solve(lm_xy[a], lm_xy[b], planner=config.planner, time_budget_s=budget,
                        max_iterations=config.max_iterations, range_mm=config.range_mm,
                        goal_bias=config.goal_bias)
        if not r.solved:
            raise CtendoError(f"segment {a}->{b}: planner {config.planner} found no path within "
                              f"its {budget:.3g} s of the {config.time_budget_s:g} s budget "
                              f"(seed {seed}); try a larger --time-budget or another --planner",
                              source)
        raw.append(r.xy)
        seg_info.append({"segment": f"{a}->{b}", "time_s": r.time_s,
                         "first_solution_s": _finite(r.first_solution_s),
                         "raw_length_mm": r.length_mm, "first_length_mm": _finite(r.first_length_mm),
                         "iterations": r.iterations, "terminated_by": r.terminated_by,
                         "budget_s": budget})
    plan_s = time.perf_counter() - t0

    # -- post-processing (each candidate validated; the first that passes the 3-D check wins)
    t0 = time.perf_counter()
    cut = [shortcut(p, validity) if config.shortcut else p for p in raw]
    joined_raw = np.vstack([raw[0], raw[1][1:]])
    joined_cut = np.vstack([cut[0], cut[1][1:]])
    fixed = [(0, lm_xy["nostril"], 0.0), (-1, lm_xy["target"], 0.0),
             (1, lm_xy["ostium"], config.ostium_tolerance_mm)]

    def smoothed(extra_mm: float):
        def run() -> np.ndarray:
            poly = joined_cut
            for rnd in range(config.smooth_rounds):
                if rnd > 0:
                    # shortcut again, each side of the ostium point: the smoothing has moved
                    # the contact points onto the walls, so straight runs become exact
                    k = int(np.argmin(np.linalg.norm(poly - lm_xy["ostium"], axis=1)))
                    poly = np.vstack([shortcut(poly[:k + 1], validity, densify_mm=1.0),
                                      shortcut(poly[k:], validity, densify_mm=1.0)[1:]])
                poly = relax(poly, validity, fixed=fixed, spacing_mm=config.smooth_spacing_mm,
                             iterations=config.smooth_iterations, weight=config.smooth_weight,
                             extra_mm=extra_mm)
            return poly
        return run

    candidates = []
    if config.smooth_iterations > 0:  # a second, more cautious try if the first fails a check
        candidates += [(f"smoothed (extra {e:g} mm)", smoothed(e), True) for e in (0.05, 0.15)]
    candidates += [("shortcut", lambda: joined_cut, False), ("raw", lambda: joined_raw, False)]
    chosen = None
    for name, make, smooth_ok in candidates:
        poly = make()
        if smooth_ok and not validity.polyline_ok(poly):
            continue
        # smooth curves: even arc-length resampling; polylines with corners: keep the vertices
        # (chords of an even resampling would cut a polyline's corners; subdividing each
        # edge keeps every waypoint segment on the validated polyline)
        wp = resample(poly, config.step_mm) if smooth_ok else densify(poly, config.step_mm)
        v_clear, e_min = dense_clearance_3d(sdf, ct_from_plane, wp, step_mm=config.check_step_mm)
        if v_clear.min() >= required and e_min.min() >= required:
            chosen = (name, wp, v_clear, e_min)
            break
    if chosen is None:
        raise CtendoError(f"the planned path failed the 3-D clearance check (>= {required:.2f} mm)"
                          f" after post-processing; try a larger margin_mm", source)
    post_s = time.perf_counter() - t0
    name, wp, v_clear, e_min = chosen

    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    kappa = curvature(wp)
    limit = float(max_curvature_per_mm)
    exceeded = kappa > limit if np.isfinite(limit) else np.zeros(len(wp), bool)
    wp_lps = plane_to_lps(ct_from_plane, wp)
    ostium_index = int(np.argmin(np.linalg.norm(wp - lm_xy["ostium"], axis=1)))
    total_s = time.perf_counter() - t_start
    details = {
        "segments": seg_info,
        # None where the planner publishes solutions only when it stops (BIT*)
        "first_solution_s": (None if any(s["first_solution_s"] is None for s in seg_info)
                             else float(sum(s["first_solution_s"] for s in seg_info))),
        "raw_length_mm": float(polyline_length(joined_raw)),
        "shortcut_length_mm": float(polyline_length(joined_cut)),
        "postprocess": name,
        "image": {"spacing_mm": image.spacing_mm, "shape": list(image.shape),
                  "lipschitz": image.lipschitz, "edge_step_mm": validity.step_mm,
                  "threshold_mm": validity.threshold_mm},
        "timing_s": {"image": image_s, "plan": plan_s, "postprocess": post_s, "total": total_s},
        "ostium_offset_mm": float(np.linalg.norm(wp[ostium_index] - lm_xy["ostium"])),
        "curvature_exceeded_arc_mm": _runs(arc, exceeded),
        "reproducible": all(s["terminated_by"] != "time" for s in seg_info),
        "labels": labels,
    }
    return PlannedPath(
        waypoints_lps=wp_lps, waypoints_plane=wp, ct_from_plane=ct_from_plane, landmarks_lps=lm,
        arc_length_mm=arc, clearance_mm=v_clear, required_clearance_mm=required,
        d_o_mm=float(d_o_mm), scope_radius_mm=float(scope_radius_mm), length_mm=float(arc[-1]),
        min_clearance_mm=float(min(v_clear.min(), e_min.min())), planner=config.planner,
        seed=int(seed), curvature_per_mm=kappa, time_s=total_s, max_curvature_per_mm=limit,
        curvature_exceeded=exceeded, ostium_index=ostium_index, details=details)


def _finite(x: float) -> float | None:
    """JSON has no NaN: unknown figures are written as null."""
    return float(x) if np.isfinite(x) else None


def _runs(arc: np.ndarray, flags: np.ndarray) -> list[list[float]]:
    """[start, end] arc-length intervals (mm) where ``flags`` is set: from the first to the
    last sample of each run."""
    edges = np.diff(np.concatenate([[0], np.asarray(flags, dtype=np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [[float(arc[a]), float(arc[b])] for a, b in zip(starts, ends)]
