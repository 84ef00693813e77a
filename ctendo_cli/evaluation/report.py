"""report.md from the metrics document: tables beside the paper's numbers, figures, definitions.

:func:`render_report` is a pure function of the dict written to metrics.json, so a report can
be rebuilt from metrics.json alone.
"""

from __future__ import annotations

from typing import Any, Sequence

DEFINITIONS = [
    ("Selected waypoints", "{n} points equally spaced by arc length along the planned path, "
     "both ends included (the paper's seven waypoints spread along the feasible path)."),
    ("Waypoint error", "distance from a selected waypoint to the closest point of the true tip "
     "trace (the polyline through every recorded tip position). Per trial: RMSE and max over "
     "the waypoints. Per waypoint (Fig. 10b): RMSE over trials. The number compared with the "
     "paper's 1.48 mm (its \"average RMSE for five experiments\") is the RMSE over every "
     "(trial, waypoint) pair: the RMS of the per-trial RMSEs and of the Fig. 10b bars alike."),
    ("Path error", "distance of every recorded true tip position to the closest point of the "
     "planned path, from the first tick whose closest path point lies beyond the path's start "
     "(the approach from outside the nostril is left out)."),
    ("True tip, planned path", "the tip where it really was (simulated ground truth) against "
     "the planned path mapped into the robot base with the TRUE phantom pose, so registration "
     "error counts as error."),
    ("Out-of-plane error", "RMSE of the tip's distance from the plane gamma_p."),
    ("Pixels", "mm divided by the image scale on gamma_p ({mm_per_px:.4f} mm/px, from "
     "{mm_per_px_source})."),
    ("Image processing time", "mean over a trial's frames of the tip-detection time per frame "
     "(paper: LISA segmentation on each CT frame, Table II)."),
    ("Recognition success rate", "frames in which the detector found the tip (run.npz has a "
     "measured tip at that tick), over frames processed (an image processing time recorded). "
     "run-control's supervisor may still gate a found tip out as an outlier; its counts are "
     "listed beside."),
    ("Success, time to target", "as recorded by run-control (run.json): the tip reached the "
     "target within its tolerance; time from the start of the run."),
    ("Min clearance", "smallest distance of the scope body to the cavity wall over a trial "
     "(run-control's min_clearance_mm); a tick below {threshold:g} mm ({threshold_source}) "
     "violates the obstacle constraint of eq. 7, below 0 the scope touches the wall."),
]


def _f(v: Any, digits: int = 2, unit: str = "") -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v}{unit}"
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if x != x:  # NaN
        return "–"
    return f"{x:.{digits}f}{unit}"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines)


def _mean(summary: dict, key: str) -> Any:
    return summary["per_metric"].get(key, {}).get("mean")


def _paper_table(doc: dict) -> str:
    s, p, k = doc["summary"], doc["paper"], doc.get("kinematics")
    n = s["n_trials"]
    rows = [
        [f"RMSE at the {doc['waypoints']['n']} selected waypoints (all trials)",
         f"{_f(s['waypoint_rmse_mm'])} mm ({_f(s['waypoint_rmse_px'], 1)} px)",
         f"{p['waypoint_rmse_mm']:.2f} mm"],
        ["Largest waypoint error",
         f"{_f(s['max_waypoint_error_mm'])} mm ({_f(s['max_waypoint_error_px'], 1)} px)",
         f"within {p['max_error_px']:g} px"],
        ["Success rate", f"{_f(s['success_rate_pct'], 0, ' %')} ({s['n_success']}/{n})",
         f"{p['success_rate_pct']:.0f} % ({p['n_trials']}/{p['n_trials']})"],
        ["Time to target (mean over successful trials)",
         _f(_mean(s, "time_to_target_s"), 1, " s"), f"{p['time_to_target_s']:.0f} s"],
        ["Image processing time per frame (mean of trial means)",
         _f(_mean(s, "image_time_mean_s"), 4, " s"), f"{p['image_time_s']:.2f} s"],
        ["Recognition success rate", _f(s["recognition_rate_pct"], 1, " %"),
         f"{p['recognition_rate_pct']:.0f} %"],
        ["Image scale", f"{doc['mm_per_px']:.4f} mm/px", f"{p['mm_per_px']:.2f} mm/px"],
    ]
    if k is not None:
        rows += [
            ["Kinematics RMSE, endoscope tip (compensated)", _f(k.get("tip_rmse_after_mm"),
                                                               2, " mm"),
             f"{p['kinematics_tip_rmse_mm']:.2f} mm"],
            ["Kinematics RMSE, wrist joints (compensated)", _f(k.get("wrist_rmse_after_mm"),
                                                              2, " mm"),
             f"{p['kinematics_wrist_rmse_mm']:.2f} mm"],
            ["theta_rz", _f(k["theta_rz"], 4, " rad"), f"{p['theta_rz']:.4f} rad"],
            ["K_c (diagonal)", ", ".join(_f(x, 4) for x in k["k_c"]),
             ", ".join(f"{x:.4f}" for x in p["k_c"])],
        ]
    else:
        rows.append(["Kinematics RMSE tip / wrist", "– (no --calibration given)",
                     f"{p['kinematics_tip_rmse_mm']:.2f} / {p['kinematics_wrist_rmse_mm']:.2f} mm"])
    return _table(["Quantity", f"ctendo ({n} trial{'s' if n != 1 else ''})", "Paper"], rows)


def _table2(doc: dict) -> str:
    p = doc["paper"]
    paper_t = p["image_time_per_trial_s"]
    rows = []
    for i, m in enumerate(doc["trials"]):
        c = m.get("detection_counts", {})
        gate = (f"{c['accepted']} / {c.get('outliers', 0)} / {c.get('not_found', 0)}"
                if "accepted" in c else "–")
        rows.append([m["name"], _f(m["image_time_mean_s"], 4), _f(m["recognition_rate_pct"], 1),
                     f"{m['n_detected']}/{m['n_images']}", gate,
                     _f(paper_t[i], 2) if i < len(paper_t) else "–",
                     _f(p["recognition_rate_pct"], 0) if i < len(paper_t) else "–"])
    s = doc["summary"]
    rows.append(["**mean**", _f(_mean(s, "image_time_mean_s"), 4),
                 _f(s["recognition_rate_pct"], 1), f"{s['n_detected']}/{s['n_images']}", "",
                 _f(p["image_time_s"], 2), _f(p["recognition_rate_pct"], 0)])
    return _table(["Trial", "Image process time (s/frame)", "Recognition success (%)",
                   "Frames with the tip found/taken", "Accepted / gated out / not found "
                   "(run.json)", "Paper: time (s)", "Paper: recognition (%)"], rows)


def _accuracy_table(doc: dict) -> str:
    rows = []
    for m in doc["trials"]:
        rows.append([m["name"], _f(m["waypoint_rmse_mm"]), _f(m["waypoint_rmse_px"], 1),
                     _f(m["waypoint_max_mm"]), _f(m["waypoint_max_px"], 1),
                     _f(m["path_rmse_mm"]), _f(m["path_max_mm"]),
                     _f(m["out_of_plane_rmse_mm"]), _f(m["final_error_mm"]),
                     _f(m["tip_localisation_rmse_mm"])])
    s = doc["summary"]
    rows.append(["**mean**"] + [_f(_mean(s, k), d) for k, d in (
        ("waypoint_rmse_mm", 2), ("waypoint_rmse_px", 1), ("waypoint_max_mm", 2),
        ("waypoint_max_px", 1), ("path_rmse_mm", 2), ("path_max_mm", 2),
        ("out_of_plane_rmse_mm", 2), ("final_error_mm", 2), ("tip_localisation_rmse_mm", 2))])
    p = doc["paper"]
    rows.append(["paper", f"{p['waypoint_rmse_mm']:.2f}",
                 f"{p['waypoint_rmse_mm'] / p['mm_per_px']:.1f}", "–", f"≤ {p['max_error_px']:g}",
                 "–", "–", "–", "–", "–"])
    return _table(["Trial", "Waypoint RMSE (mm)", "(px)", "Waypoint max (mm)", "(px)",
                   "Path RMSE (mm)", "Path max (mm)", "Out-of-plane RMSE (mm)",
                   "Final tip-target (mm)", "Tip measurement RMSE (mm)"], rows)


def _waypoint_table(doc: dict) -> str:
    trials = doc["trials"]
    s = doc["summary"]
    arc = doc["waypoints"]["arc_length_mm"]
    rows = []
    for j in range(doc["waypoints"]["n"]):
        rows.append([str(j + 1), _f(arc[j], 1)]
                    + [_f(m["waypoint_error_mm"][j]) for m in trials]
                    + [_f(s["waypoint_rmse_over_trials_mm"][j]),
                       _f(s["waypoint_rmse_over_trials_px"][j], 1)])
    rows.append(["**RMSE**", ""] + [_f(m["waypoint_rmse_mm"]) for m in trials]
                + [_f(s["waypoint_rmse_mm"]), _f(s["waypoint_rmse_px"], 1)])
    return _table(["Waypoint", "Arc length (mm)"] + [f"{m['name']} (mm)" for m in trials]
                  + ["RMSE over trials (mm)", "(px)"], rows)


def _success_table(doc: dict) -> str:
    rows = []
    for m in doc["trials"]:
        faults = ", ".join(str(f) for f in m["faults"]) if m["faults"] else "none"
        status = ", ".join(f"{k}: {v}" for k, v in sorted(m["status_counts"].items()))
        rows.append([m["name"], _f(m["success"]), m.get("final_status", "–"),
                     _f(m["time_to_target_s"], 1), _f(m["duration_s"], 1), m["n_samples"], faults,
                     status])
    s = doc["summary"]
    rows.append(["**all**", f"{s['n_success']}/{s['n_trials']}", "",
                 _f(_mean(s, "time_to_target_s"), 1), _f(_mean(s, "duration_s"), 1), "", "", ""])
    rows.append(["paper", f"{doc['paper']['n_trials']}/{doc['paper']['n_trials']}", "",
                 f"{doc['paper']['time_to_target_s']:.0f}", "", "", "", ""])
    return _table(["Trial", "Success", "Final status", "Time to target (s)", "Duration (s)",
                   "Ticks", "Faults", "Ticks per status"], rows)


def _safety_table(doc: dict) -> str:
    rows = []
    for m in doc["trials"]:
        rows.append([m["name"], _f(m["min_clearance_mm"]),
                     f"{m['clearance_violation_ticks']} ({_f(m['clearance_violation_time_s'], 2)} s)",
                     m["contact_ticks"], _f(m["joint_limit_violation_ticks"]),
                     _f(m["speed_limit_violation_ticks"])])
    s = doc["summary"]
    rows.append(["**all**", _f(s["min_clearance_mm"]), s["clearance_violation_ticks"],
                 s["contact_ticks"], _f(s["joint_limit_violation_ticks"]),
                 _f(s["speed_limit_violation_ticks"])])
    return _table(["Trial", "Min clearance (mm)",
                   f"Ticks below d_o = {doc['clearance_threshold_mm']:g} mm", "Ticks in contact",
                   "Ticks outside joint limits", "Ticks over speed limits"], rows)


def _solver_table(doc: dict) -> str:
    rows = []
    for m in doc["trials"] + [{"name": "**all**", "solve_time_ms": doc["summary"]["solve_time_ms"]}]:
        st = m["solve_time_ms"]
        rows.append([m["name"], st["n"], _f(st["mean"], 3), _f(st["median"], 3), _f(st["p95"], 3),
                     _f(st["max"], 3)])
    return _table(["Trial", "QP solves", "Mean (ms)", "Median (ms)", "95th pct (ms)", "Max (ms)"],
                  rows)


def _kinematics_section(doc: dict) -> str:
    k = doc.get("kinematics")
    if k is None:
        return "No calibration given (`--calibration calibration.json`)."
    p = doc["paper"]
    rows = [
        ["Tip RMSE (mm)", _f(k.get("tip_rmse_before_mm")), _f(k.get("tip_rmse_after_mm")),
         f"{p['kinematics_tip_rmse_mm']:.2f}"],
        ["Wrist RMSE (mm)", _f(k.get("wrist_rmse_before_mm")), _f(k.get("wrist_rmse_after_mm")),
         f"{p['kinematics_wrist_rmse_mm']:.2f}"],
    ]
    text = _table(["", "Uncompensated model", "Compensated model", "Paper (compensated)"], rows)
    text += (f"\n\nIdentified compensation: theta_rz = {k['theta_rz']:.4f} rad (paper "
             f"{p['theta_rz']:.4f}); K_c = diag({', '.join(f'{x:.4f}' for x in k['k_c'])}) "
             f"(paper diag({', '.join(f'{x:.4f}' for x in p['k_c'])})).")
    if k.get("source"):
        text += f" RMSEs from {k['source']}."
    return text


def render_report(doc: dict[str, Any], figures: Sequence[tuple[str, str]]) -> str:
    """Markdown report of the evaluation.

    Parameters
    ----------
    doc
        The metrics document (what metrics.json holds, without schema/manifest).
    figures
        ``(file name, caption)`` pairs, files beside report.md.
    """
    s = doc["summary"]
    n = s["n_trials"]
    inputs = doc["inputs"]
    parts = [
        "# ctendo evaluation report",
        "",
        f"{n} trial{'s' if n != 1 else ''} of closed-loop path following, evaluated against "
        f"the planned path `{inputs['path']}` and the paper's Experiments section "
        "(Section III: Table II, Fig. 6, Fig. 10).",
        "",
        "Runs: " + ", ".join(f"`{r}`" for r in inputs["runs"]) + ".",
        f"Image scale: {doc['mm_per_px']:.4f} mm/px ({doc['mm_per_px_source']}).",
        "",
        "## Against the paper",
        "",
        _paper_table(doc),
        "",
        "The paper ran LISA on a GPU per C-arm frame; ctendo's detector and simulated C-arm make "
        "image processing much faster, so that row compares method budgets, not like for like. "
        "The paper's two accuracy figures disagree with each other: 1.48 mm is "
        f"{doc['paper']['waypoint_rmse_mm'] / doc['paper']['mm_per_px']:.1f} px at its "
        f"{doc['paper']['mm_per_px']:.2f} mm/px, above its \"all errors within "
        f"{doc['paper']['max_error_px']:g} pixels\".",
        "",
        "## Table II: image processing and recognition",
        "",
        _table2(doc),
        "",
        "## Path-following accuracy",
        "",
        _accuracy_table(doc),
        "",
        "### Error at each selected waypoint (Fig. 10b)",
        "",
        _waypoint_table(doc),
        "",
        "## Success and time to target",
        "",
        _success_table(doc),
        "",
        "## Safety: clearance and constraints",
        "",
        _safety_table(doc),
        "",
        "## Controller: QP solve time",
        "",
        _solver_table(doc),
        "",
        "## Kinematics verification (Fig. 6)",
        "",
        _kinematics_section(doc),
        "",
        "## Figures",
        "",
    ]
    for i, (name, caption) in enumerate(figures, start=1):
        parts += [f"![Figure {i}]({name})", "", f"*Figure {i}. {caption}* (`{name}`)", ""]
    if not figures:
        parts += ["No figures were made.", ""]
    fmt = {"n": doc["waypoints"]["n"], "mm_per_px": doc["mm_per_px"],
           "mm_per_px_source": doc["mm_per_px_source"],
           "threshold": doc["clearance_threshold_mm"],
           "threshold_source": doc["clearance_threshold_source"]}
    parts += ["## Definitions", ""]
    parts += [f"- **{name}**: {text.format(**fmt)}" for name, text in DEFINITIONS]
    parts += ["", "Machine-readable numbers: `metrics.json` beside this file.", ""]
    return "\n".join(parts)
