"""`ctendo evaluate`: metrics, figures and report.md of closed-loop runs against the plan."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import require_file, require_suffix

_HELP = """Score run-control trials against the planned path, as in the paper's Experiments.

Writes report.md (tables beside the paper's 1.48 mm, 1.16 s, 100 %, 81 s, 1.11/0.32 mm),
metrics.json and PNG figures (Fig. 10a paths on the CT plane, Fig. 10b RMSE per waypoint,
error and clearance over time, Fig. 6 kinematics verification) into --out-dir, and prints the
path of report.md.

Example:

    ctendo evaluate out/experiment/run-*/run.npz --path out/demo/plan/path.json
    --calibration out/demo/calib/calibration.json --ct out/demo/phantom/ct --out-dir report/
"""


@app.command("evaluate", help=_HELP, no_args_is_help=True)
def evaluate_cmd(
    runs: Annotated[list[Path], typer.Argument(
        help="run.npz files of run-control (run.json beside each is read too).",
        dir_okay=False)],
    path: Annotated[Path, typer.Option("--path", help="path.json the runs followed.",
                                       dir_okay=False)],
    out_dir: Annotated[Path, typer.Option("--out-dir", help="Folder for report.md, metrics.json "
                                          "and the figures.", file_okay=False,
                                          rich_help_panel="Outputs")],
    calibration: Annotated[Optional[Path], typer.Option(
        "--calibration", help="calibration.json: compensation terms and kinematics RMSEs.",
        dir_okay=False)] = None,
    calib_data: Annotated[Optional[Path], typer.Option(
        "--calib-data", help="calib-data.npz: recompute the model vs measured trajectories of "
        "Fig. 6 (with --calibration).", dir_okay=False)] = None,
    image_map: Annotated[Optional[Path], typer.Option(
        "--image-map", help="image_map.json: mm per pixel on the plane (default: the C-arm's "
        "pixel_mm_at_iso in configs/setup.toml).", dir_okay=False)] = None,
    ct: Annotated[Optional[Path], typer.Option(
        "--ct", help="CT (DICOM folder or .nii/.nii.gz) drawn on the plane behind the traces.")
    ] = None,
    cavity: Annotated[Optional[Path], typer.Option(
        "--cavity", help="cavity.npz: draw the cavity mask behind the traces (if no --ct).",
        dir_okay=False)] = None,
    robot_urdf: Annotated[Optional[Path], typer.Option(
        "--robot-urdf", help="The arm's URDF the runs used (default: the built-in Rizon 4): its "
        "joint limits score the runs.", dir_okay=False)] = None,
    n_waypoints: Annotated[Optional[int], typer.Option(
        "--n-waypoints", min=2, max=limits.MAX_EVAL_WAYPOINTS, help="Selected waypoints along the path [default: 7].")] = None,
    mm_per_px: Annotated[Optional[float], typer.Option(
        "--mm-per-px", min=1e-6, help="Image scale on the plane, overrides --image-map.")] = None,
    clearance_threshold: Annotated[Optional[float], typer.Option(
        "--clearance-threshold", help="Clearance (mm) below which a tick violates the obstacle "
        "constraint [default: d_o of path.json].")] = None,
    path_tolerance: Annotated[Optional[float], typer.Option(
        "--path-tolerance", min=1e-6, help="How far (mm) a run's path may lie from path.json "
        "and from the other runs' [default: 1.0].")] = None,
) -> None:
    for r in runs:
        require_suffix(r, (".npz",), "RUNS")
    require_suffix(path, (".json",), "--path")
    from ctendo_cli.evaluation import evaluate as stage
    from ctendo_cli.evaluation import inputs, metrics
    from ctendo_cli.io.artifacts import CALIBRATION, Manifest, read_json
    from ctendo_cli.segmentation.cavity_io import read_cavity

    cfg = stage.load_evaluate_config({
        "n_waypoints": n_waypoints, "mm_per_px": mm_per_px,
        "clearance_threshold_mm": clearance_threshold, "path_tolerance_mm": path_tolerance})
    manifest = Manifest.start("evaluate", inputs=[*runs, path, calibration, calib_data, image_map,
                                                  ct, cavity], config=cfg)
    planned = inputs.load_path(require_file(path))
    loaded = inputs.with_unique_names([inputs.load_run(require_file(r)) for r in runs])

    imap = None
    if image_map is not None:
        from ctendo_cli.calibration.image_map import load_image_map

        imap = load_image_map(require_file(image_map))
    scale, scale_source = stage.resolve_mm_per_px(cfg, planned, image_map=imap,
                                                  image_map_source=image_map)
    threshold, threshold_source = stage.resolve_clearance_threshold(cfg, planned)
    joint_lims = stage.joint_limits(robot_urdf)
    ev = metrics.evaluate_trials(
        loaded, planned, n_waypoints=cfg.n_waypoints, mm_per_px=scale,
        clearance_threshold_mm=threshold, path_tolerance_mm=cfg.path_tolerance_mm,
        min_motion_mm=cfg.min_motion_mm, limit_tolerance=cfg.limit_tolerance, **joint_lims)

    kin = kin_traj = None
    if calibration is not None:
        calib_doc = read_json(require_file(calibration), CALIBRATION)
        kin = metrics.kinematics_summary(calib_doc)
        kin["source"] = str(calibration)
        kin_traj = stage.kinematics_trajectories(
            calib_doc, calibration,
            calib_data=None if calib_data is None else require_file(calib_data))
        if kin_traj is not None:
            kin.update(kin_traj.summary())

    background, background_label = None, "a blank background (no --ct or --cavity given)"
    if ct is not None:
        from ctendo_cli.io.dicom import read_ct

        background = stage.volume_background(read_ct(ct), planned, kind="ct")
        background_label = f"the CT resampled on the plane ({ct})"
    elif cavity is not None:
        background = stage.volume_background(read_cavity(cavity), planned, kind="mask")
        background_label = f"the segmented cavity (white) on the plane ({cavity})"

    doc = stage.metrics_document(
        ev, planned, mm_per_px=scale, mm_per_px_source=scale_source,
        clearance_threshold_mm=threshold, clearance_threshold_source=threshold_source,
        kinematics=kin, inputs={"runs": [str(r) for r in runs], "path": str(path),
                                "calibration": None if calibration is None else str(calibration),
                                "image_map": None if image_map is None else str(image_map),
                                "ct": None if ct is None else str(ct),
                                "cavity": None if cavity is None else str(cavity)})
    written = stage.write_outputs(out_dir, ev, doc, config=cfg, background=background,
                                  background_label=background_label, kinematics_traj=kin_traj,
                                  manifest=manifest)
    s = ev.summary
    console.note(f"{s['n_trials']} trial(s): waypoint RMSE {s['waypoint_rmse_mm']:.2f} mm "
                 f"(paper 1.48), success {s['n_success']}/{s['n_trials']}; "
                 f"{len(written)} files in {out_dir}")
    console.result(str(written[0]))
