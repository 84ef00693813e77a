"""`ctendo landmarks` (issue #24): nostril, ostium and target proposed from cavity.npz.

Glue only: flags -> config -> :func:`ctendo_cli.landmarks.stage.run_landmarks`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import require_file, require_suffix


@app.command(
    "landmarks",
    no_args_is_help=True,
    help=(
        "Propose the nostril, the maxillary sinus ostium and the target from a segmented "
        "cavity (segment-ct's cavity.npz, from a CT with or without landmarks), for `plan`.\n\n"
        "Nostril: inside the cavity's opening at the skin on --side. Ostium: the neck of the "
        "widest route from the nostril into the maxillary sinus (with its diameter). Target: "
        "--target-rule depth (12 mm beyond the ostium along that route) or clearance (the "
        "sinus's widest point). Each point has a confidence and a description. Writes Slicer "
        "Markups (LPS; open, check and drag them in Slicer) and landmarks.json beside it (the "
        "route, clearances, and with --reference the distances to other landmarks). Exits 1 "
        "with the reason when there is no nostril, no sinus on that side, or an ostium "
        "narrower than the scope.\n\n"
        "Example: ctendo landmarks out/demo/segment/cavity.npz --out "
        "out/demo/landmarks/landmarks.mrk.json"
    ),
)
def landmarks_cmd(
    cavity: Annotated[Path, typer.Argument(help="cavity.npz from segment-ct (ctendo.cavity/1).",
                                           dir_okay=False)],
    out: Annotated[Path, typer.Option("--out", help="landmarks.mrk.json to write (landmarks.json "
                                      "goes beside it).", dir_okay=False, rich_help_panel="Outputs")],
    side: Annotated[Optional[str], typer.Option(
        "--side", help="left | right: the patient's side (default configs/landmarks.toml).")] = None,
    target_rule: Annotated[Optional[str], typer.Option(
        "--target-rule", help="depth | clearance (default configs/landmarks.toml).")] = None,
    reference: Annotated[Optional[Path], typer.Option(
        "--reference", help="Landmarks to compare with (e.g. the phantom's): distances are "
        "reported.", dir_okay=False)] = None,
    endoscope_config: Annotated[Optional[Path], typer.Option(
        "--endoscope-config", help="Endoscope TOML (default configs/endoscope.toml): the "
        "clearance the scope needs at the ostium.", dir_okay=False)] = None,
) -> None:
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config
    from ctendo_cli.landmarks.config import load_landmarks_config
    from ctendo_cli.landmarks.stage import report_path, run_landmarks
    from ctendo_cli.planning.landmarks import read_landmarks

    require_suffix(out, (".mrk.json",), "--out")
    if side is not None and side not in ("left", "right"):
        raise typer.BadParameter("must be left or right", param_hint="--side")
    if target_rule is not None and target_rule not in ("depth", "clearance"):
        raise typer.BadParameter("must be depth or clearance", param_hint="--target-rule")
    require_file(cavity)
    ref = read_landmarks(require_file(reference)) if reference is not None else None
    cfg = load_landmarks_config({"side": side, "target_rule": target_rule})
    endo = load_endoscope_config(endoscope_config)
    prop, dist = run_landmarks(cavity, out, config=cfg,
                               required_clearance_mm=endo.d_o_mm + endo.scope_radius_mm,
                               reference=ref, inputs=[reference, endoscope_config])
    for k, p in prop.points_lps.items():
        extra = f", {dist[k]:.2f} mm from the reference" if k in dist else ""
        console.note(f"{k}: ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) LPS, clearance "
                     f"{prop.clearance_mm[k]:.1f} mm, confidence {prop.confidence[k]:.2f}{extra}")
    console.note(f"ostium diameter {prop.ostium_diameter_mm:.1f} mm; sinus "
                 f"{prop.info['sinus_chamber_ml']:.1f} mL; {prop.info['time_s']:.2f} s; report "
                 f"{report_path(out)}")
    console.result(str(out))
