"""Landmark proposal against the phantom's truth (issue #24; ``make eval-landmarks``).

Per phantom seed: the phantom and its CT (``phantom``), segment-ct *without* landmarks (as a
user's CT has none), ``ctendo landmarks``, then ``plan`` from the proposed points. Figures:
nostril and ostium within their tolerance of the phantom's landmarks, the target inside the
sinus (the truth cavity cut by a ball at the true ostium: the part holding the true target)
with the clearance it needs, plan succeeding; with intervals. A blocked ostium must be an
error with its reason, not a point. Work folders are reused where their files exist.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.evaluation.stats import wilson

NOSTRIL_TOL_MM = 3.0
OSTIUM_TOL_MM = 2.0
TARGET_MIN_CLEARANCE_MM = 3.0


def phantom_case(work: Path, seed: int, *, block_ostium: bool = False) -> Path:
    """``work/seed-N[-blocked]/`` holding ``phantom/`` and ``segment/cavity.npz`` (made if missing)."""
    from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
    from ctendo_cli.phantom.ct_phantom_io import save_phantom
    from ctendo_cli.segmentation.stage import run_segment

    case = Path(work) / (f"seed-{seed}" + ("-blocked" if block_ostium else ""))
    if not (case / "phantom" / "truth.npz").is_file():
        cfg = load_phantom_config({"block_ostium": True} if block_ostium else None)
        save_phantom(case / "phantom", make_phantom(seed, cfg), seed=seed, config=cfg)
    if not (case / "segment" / "cavity.npz").is_file():
        run_segment(case / "phantom" / "ct", case / "segment")
    return case


def _in_sinus(truth, landmarks: dict[str, np.ndarray], point_lps: np.ndarray,
              split_radius_mm: float) -> bool:
    from ctendo_cli.phantom.anatomy import CAVITY

    labels = truth["labels"]
    M = truth["ijk_to_lps"]
    inv = np.linalg.inv(M)
    sp = np.linalg.norm(M[:3, :3], axis=0)[::-1]
    o = frames.apply(inv, landmarks["ostium"][None])[0][::-1]
    kk, jj, ii = np.indices(labels.shape, sparse=True)
    d2 = ((kk - o[0]) * sp[0]) ** 2 + ((jj - o[1]) * sp[1]) ** 2 + ((ii - o[2]) * sp[2]) ** 2
    lab, _ = ndimage.label((labels == CAVITY) & (d2 > split_radius_mm ** 2))

    def comp(p):
        kji = np.rint(frames.apply(inv, p[None])[0][::-1]).astype(int)
        if np.any(kji < 0) or np.any(kji >= labels.shape):
            return 0
        return int(lab[tuple(kji)])

    sinus = comp(landmarks["target"])
    return sinus > 0 and comp(point_lps) == sinus


def evaluate_case(case: Path, *, config, required_clearance_mm: float, plan: bool = True,
                  seed: int = 0) -> dict:
    """One phantom's row: errors, target checks, plan outcome, time of the proposal."""
    from ctendo_cli.io.artifacts import TRUTH, read_npz
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config
    from ctendo_cli.landmarks.propose import propose_landmarks
    from ctendo_cli.landmarks.stage import read_openings
    from ctendo_cli.planning.landmarks import read_landmarks
    from ctendo_cli.segmentation.airway import load_segment_config
    from ctendo_cli.segmentation.cavity_io import read_cavity

    cav_path = case / "segment" / "cavity.npz"
    cav = read_cavity(cav_path)
    truth_lm = read_landmarks(case / "phantom" / "landmarks.mrk.json")
    t0 = time.perf_counter()
    try:
        prop = propose_landmarks(cav["sdf_mm"], cav["ijk_to_lps"], read_openings(cav, cav_path),
                                 config=config, required_clearance_mm=required_clearance_mm)
    except CtendoError as exc:
        return {"case": case.name, "proposed": False, "error": str(exc),
                "time_s": time.perf_counter() - t0}
    row = {"case": case.name, "proposed": True, "time_s": time.perf_counter() - t0,
           "error_mm": {k: float(np.linalg.norm(prop.points_lps[k] - truth_lm[k])) for k in truth_lm},
           "clearance_mm": prop.clearance_mm, "confidence": prop.confidence,
           "ostium_diameter_mm": prop.ostium_diameter_mm}
    truth = read_npz(case / "phantom" / "truth.npz", TRUTH)
    row["target_in_sinus"] = _in_sinus(truth, truth_lm, prop.points_lps["target"],
                                       load_segment_config().ostium_split_radius_mm)
    if plan:
        from ctendo_cli.config import load_section
        from ctendo_cli.planning.planner import PlanConfig, plan_path
        from ctendo_cli.segmentation.sdf import SignedDistanceField

        cfg = load_section("plan", PlanConfig)
        endo = load_endoscope_config()
        try:
            p = plan_path(SignedDistanceField.from_cavity(cav), prop.points_lps, config=cfg,
                          d_o_mm=endo.d_o_mm, scope_radius_mm=endo.scope_radius_mm,
                          max_curvature_per_mm=endo.max_curvature_per_mm, seed=seed)
            row["plan"] = {"ok": True, "length_mm": p.length_mm, "min_clearance_mm": p.min_clearance_mm}
        except CtendoError as exc:
            row["plan"] = {"ok": False, "error": str(exc)}
    return row


def summarise(rows: list[dict], blocked: list[dict]) -> dict:
    """Rates with 95 % Wilson intervals over the cases (see the module docstring)."""
    n = len(rows)

    def rate(pred) -> dict:
        k = sum(1 for r in rows if r["proposed"] and pred(r))
        return {"k": k, "n": n, "rate": k / n if n else float("nan"), "interval": wilson(k, n)}

    err = lambda r, name: r["error_mm"][name]  # noqa: E731
    times = [r["time_s"] for r in rows]
    return {
        "proposed": rate(lambda r: True),
        "nostril_within_3mm": rate(lambda r: err(r, "nostril") <= NOSTRIL_TOL_MM),
        "ostium_within_2mm": rate(lambda r: err(r, "ostium") <= OSTIUM_TOL_MM),
        "target_in_sinus_3mm": rate(lambda r: r["target_in_sinus"]
                                    and r["clearance_mm"]["target"] >= TARGET_MIN_CLEARANCE_MM),
        "plan_ok": rate(lambda r: r.get("plan", {}).get("ok", False)),
        "median_error_mm": {k: float(np.median([r["error_mm"][k] for r in rows if r["proposed"]]))
                            for k in ("nostril", "ostium", "target")} if any(r["proposed"] for r in rows) else {},
        "max_error_mm": {k: float(np.max([r["error_mm"][k] for r in rows if r["proposed"]]))
                         for k in ("nostril", "ostium")} if any(r["proposed"] for r in rows) else {},
        "time_s_median": float(np.median(times)) if times else float("nan"),
        "time_s_max": float(np.max(times)) if times else float("nan"),
        "blocked_refused": {"k": sum(1 for b in blocked if not b["proposed"]), "n": len(blocked)},
        "blocked_reasons": sorted({b.get("error", "") for b in blocked if not b["proposed"]}),
    }


def evaluate_landmarks(seeds, work: Path, *, config, blocked_seeds=(), plan: bool = True,
                       log=None) -> dict:
    """Rows and summary over phantom ``seeds`` (and blocked-ostium ``blocked_seeds``)."""
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config

    log = log or (lambda m: None)
    endo = load_endoscope_config()
    need = endo.d_o_mm + endo.scope_radius_mm
    rows, blocked = [], []
    for s in seeds:
        rows.append(evaluate_case(phantom_case(work, s), config=config, required_clearance_mm=need,
                                  plan=plan, seed=s))
        log(format_row(rows[-1]))
    for s in blocked_seeds:
        blocked.append(evaluate_case(phantom_case(work, s, block_ostium=True), config=config,
                                     required_clearance_mm=need, plan=False))
        log(format_row(blocked[-1]))
    return {"rows": rows, "blocked": blocked, "summary": summarise(rows, blocked)}


def format_row(r: dict) -> str:
    if not r["proposed"]:
        return f"{r['case']:>16}: not proposed: {r['error']}"
    e = r["error_mm"]
    plan = r.get("plan", {})
    return (f"{r['case']:>16}: nostril {e['nostril']:.2f} mm, ostium {e['ostium']:.2f} mm "
            f"(diameter {r['ostium_diameter_mm']:.1f}), target in sinus {r['target_in_sinus']} "
            f"clearance {r['clearance_mm']['target']:.1f} mm, plan "
            f"{'ok' if plan.get('ok') else plan.get('error', '-')}, {r['time_s']:.2f} s")
