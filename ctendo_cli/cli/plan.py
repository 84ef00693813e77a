"""`ctendo plan` (issue #3): RRT path nostril -> ostium -> target on the plane gamma_p.

Glue only: flags -> config -> read cavity + landmarks -> :func:`plan_path` -> write
path.json, path.mrk.json (Slicer curve), path.ply (line set) and path.vtk (the polyline as
a Slicer model) beside ``--out``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import require_file, require_suffix

_OUT = "Outputs"
_PLANNERS = ("rrt", "rrtconnect", "rrtstar", "informedrrtstar", "bitstar")


def sibling_outputs(out: Path) -> tuple[Path, Path, Path]:
    """path.mrk.json, path.ply and path.vtk beside ``out`` (``.../path.json``)."""
    stem = out.name[: -len(".json")]
    return (out.with_name(f"{stem}.mrk.json"), out.with_name(f"{stem}.ply"),
            out.with_name(f"{stem}.vtk"))


@app.command(
    "plan",
    no_args_is_help=True,
    help=(
        "Plan the endoscope path from the nostril through the maxillary sinus ostium to the "
        "target, on the plane gamma_p through the three landmarks (paper: Path Planning), "
        "keeping clearance >= d_o + scope radius from the cavity wall.\n\n"
        "Landmarks: Slicer Markups JSON (LPS or RAS) or ctendo JSON, labels nostril, ostium, "
        "target (configurable). Writes path.json (waypoints in CT-LPS and plane coordinates, "
        "the plane frame, clearance and curvature per waypoint), path.mrk.json (Slicer curve), "
        "path.ply (line set) and path.vtk (the same polyline, which Slicer shows as a model) "
        "beside --out.\n\n"
        "Example: ctendo plan out/demo/segment/cavity.npz --landmarks "
        "out/demo/phantom/landmarks.mrk.json --seed 0 --out out/demo/plan/path.json"
    ),
)
def plan_cmd(
    cavity: Annotated[Path, typer.Argument(help="cavity.npz from segment-ct (ctendo.cavity/1).",
                                           dir_okay=False)],
    landmarks: Annotated[Path, typer.Option("--landmarks", help="Landmarks file (.mrk.json or "
                                            ".json).", dir_okay=False)],
    out: Annotated[Path, typer.Option("--out", help="path.json to write (path.mrk.json and "
                                      "path.ply, path.vtk go beside it).", dir_okay=False,
                                      rich_help_panel=_OUT)],
    planner: Annotated[Optional[str], typer.Option(
        "--planner", help=f"OMPL planner: {', '.join(_PLANNERS)} (default from "
        "configs/plan.toml).")] = None,
    time_budget: Annotated[Optional[float], typer.Option(
        "--time-budget", min=0.001, max=limits.MAX_PLAN_TIME_S, help="Planning time for both segments, s.")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Planner seed (same seed, same path).")] = 0,
    step_mm: Annotated[Optional[float], typer.Option(
        "--step", min=0.05, help="Waypoint spacing along the path, mm.")] = None,
    d_o: Annotated[Optional[float], typer.Option(
        "--d-o", min=0.0, help="Obstacle distance tolerance d_o, mm (default: endoscope config).")
    ] = None,
    scope_radius: Annotated[Optional[float], typer.Option(
        "--scope-radius", min=0.01, help="Scope radius, mm (default: endoscope config).")] = None,
    nostril_label: Annotated[Optional[str], typer.Option("--nostril-label")] = None,
    ostium_label: Annotated[Optional[str], typer.Option("--ostium-label")] = None,
    target_label: Annotated[Optional[str], typer.Option("--target-label")] = None,
    endoscope_config: Annotated[Optional[Path], typer.Option(
        "--endoscope-config", help="Endoscope TOML (default configs/endoscope.toml).",
        dir_okay=False)] = None,
) -> None:
    from ctendo_cli.config import load_section
    from ctendo_cli.io.artifacts import Manifest, StagedOutputs
    from ctendo_cli.segmentation.cavity_io import read_cavity
    from ctendo_cli.io.ply import write_line_set, write_vtk_polyline
    from ctendo_cli.io.slicer import write_curve
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config
    from ctendo_cli.planning.landmarks import read_landmarks
    from ctendo_cli.planning.path_io import save_path
    from ctendo_cli.planning.planner import PlanConfig, plan_path, select_landmarks
    from ctendo_cli.segmentation.sdf import SignedDistanceField

    require_suffix(out, (".json",), "--out")
    if out.name.endswith(".mrk.json"):
        raise typer.BadParameter("must be the path.json, not a .mrk.json", param_hint="--out")
    if planner is not None and planner not in _PLANNERS:
        raise typer.BadParameter(f"must be one of {', '.join(_PLANNERS)}", param_hint="--planner")
    require_file(cavity)
    require_file(landmarks)
    cfg = load_section("plan", PlanConfig, {
        "planner": planner, "time_budget_s": time_budget, "step_mm": step_mm, "d_o_mm": d_o,
        "scope_radius_mm": scope_radius, "nostril_label": nostril_label,
        "ostium_label": ostium_label, "target_label": target_label})
    endo = load_endoscope_config(endoscope_config)
    d_o_mm = cfg.d_o_mm if cfg.d_o_mm is not None else endo.d_o_mm
    radius_mm = cfg.scope_radius_mm if cfg.scope_radius_mm is not None else endo.scope_radius_mm
    kappa_max = (cfg.max_curvature_per_mm if cfg.max_curvature_per_mm is not None
                 else endo.max_curvature_per_mm)

    sdf = SignedDistanceField.from_cavity(read_cavity(cavity))
    lm = select_landmarks(read_landmarks(landmarks), cfg, landmarks)
    planned = plan_path(sdf, lm, config=cfg, d_o_mm=d_o_mm, scope_radius_mm=radius_mm,
                        max_curvature_per_mm=kappa_max, seed=seed, source=landmarks)

    manifest = Manifest.start("plan", inputs=[cavity, landmarks, endoscope_config],
                              config={"plan": cfg, "endoscope": endo, "d_o_mm": d_o_mm,
                                      "scope_radius_mm": radius_mm}, seed=seed)
    mrk, ply, vtk = sibling_outputs(out)
    with StagedOutputs() as staged:
        write_curve(staged.path(mrk), planned.waypoints_lps, name="ctendo path")
        write_line_set(staged.path(ply), planned.waypoints_lps)
        write_vtk_polyline(staged.path(vtk), planned.waypoints_lps, what="planned path")
        save_path(staged.path(out), planned, manifest=manifest)
    n_flag = int(planned.curvature_exceeded.sum())
    console.note(f"{cfg.planner} seed {seed}: {planned.n} waypoints, {planned.length_mm:.1f} mm, "
                 f"min clearance {planned.min_clearance_mm:.2f} mm (required "
                 f">= {planned.required_clearance_mm:.2f}), {planned.time_s * 1e3:.0f} ms")
    if n_flag:
        runs = ", ".join(f"{a:.0f}-{b:.0f}" for a, b in planned.details["curvature_exceeded_arc_mm"])
        console.warn(f"curvature above the flexible section's {kappa_max:.3f}/mm at {n_flag} "
                     f"waypoints (arc length {runs} mm; max {planned.curvature_per_mm.max():.3f}/mm)")
    if not planned.details["reproducible"]:
        console.warn("the time budget ended the search: another run with this seed may differ")
    console.result(str(out))
