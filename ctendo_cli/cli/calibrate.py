"""`ctendo calibrate ...` and `ctendo simulate calib-data` (issue #4).

Glue only: parse flags -> read files -> :mod:`ctendo_cli.calibration` /
:func:`ctendo_cli.phantom.calib_sim.simulate_calib_data` -> write files.

``calibrate`` is a group with the subcommands ``kinematics`` and ``image-map``; a first
argument that is a data file (``*.npz`` or an existing path) rather than a subcommand is
routed to ``kinematics``, so ``ctendo calibrate calib-data.npz --out calibration.json`` works.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from typer.core import TyperGroup

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app, simulate_app
from ctendo_cli.cli.common import require_file, require_suffix

_OUT = "Outputs"


class _CalibrateGroup(TyperGroup):
    """Routes ``calibrate FILE ...`` to ``calibrate kinematics FILE ...``."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and not args[0].startswith("-") and (
                args[0].endswith(".npz") or Path(args[0]).exists()):
            args = ["kinematics", *args]
        return super().parse_args(ctx, args)


calibrate_app = typer.Typer(
    cls=_CalibrateGroup,
    no_args_is_help=True,
    help=(
        "Calibrate the endoscope's kinematic compensation (theta_rz, K_c; paper eq. 4) from "
        "stereo-camera measurements, or the image mapping K (eq. 5) from point "
        "correspondences.\n\n"
        "Examples:\n\n"
        "  ctendo calibrate out/demo/calib/calib-data.npz --out out/demo/calib/calibration.json\n\n"
        "  ctendo calibrate image-map out/demo/calib/image-points.json --out "
        "out/demo/calib/image_map.json"
    ),
)
app.add_typer(calibrate_app, name="calibrate")

RobotUrdf = Annotated[Optional[Path], typer.Option(
    "--robot-urdf", help="Any 7-DOF robot URDF instead of the Rizon 4 of configs/rizon4.toml.",
    dir_okay=False)]
EndoConfig = Annotated[Optional[Path], typer.Option(
    "--endoscope-config", help="Endoscope TOML instead of configs/endoscope.toml.",
    dir_okay=False)]


@calibrate_app.command(
    "kinematics",
    no_args_is_help=True,
    help=(
        "Identify theta_rz and K_c by robust nonlinear least squares from a calib-data.npz "
        "(schema ctendo.calib_data/1: commanded joints, camera measurements of the base "
        "markers, the tip marker and the wrist-joint marker). Writes calibration.json with "
        "the terms, standard errors, the condition number of the scaled Jacobian and the RMSE "
        "of tip and wrist before/after; prints the table on stderr.\n\n"
        "Example: ctendo calibrate out/demo/calib/calib-data.npz --out "
        "out/demo/calib/calibration.json"
    ),
)
def kinematics_cmd(
    data: Annotated[Path, typer.Argument(help="calib-data.npz (schema ctendo.calib_data/1).",
                                         dir_okay=False)],
    out: Annotated[Path, typer.Option("--out", help="calibration.json to write.",
                                      dir_okay=False, rich_help_panel=_OUT)],
    robot_urdf: RobotUrdf = None,
    endoscope_config: EndoConfig = None,
    loss: Annotated[Optional[str], typer.Option(
        "--loss", help="Robust loss: linear, soft_l1, huber or cauchy.")] = None,
    noise_mm: Annotated[Optional[float], typer.Option(
        "--noise-mm", min=1e-6,
        help="Measurement noise (mm) when the file does not state it.")] = None,
) -> None:
    require_suffix(out, (".json",), "--out")
    require_suffix(data, (".npz",), "DATA")
    require_file(data)
    from ctendo_cli.calibration.config import load_calibrate_config
    from ctendo_cli.calibration.kinematic import run_kinematic_calibration
    from ctendo_cli.io.artifacts import CALIB_DATA, CALIBRATION, Manifest, read_npz, write_json

    cfg = load_calibrate_config({"loss": loss, "noise_mm": noise_mm})
    art = read_npz(data, CALIB_DATA)
    manifest = Manifest.start("calibrate", inputs=[data, robot_urdf, endoscope_config], config=cfg)
    payload, table = run_kinematic_calibration(
        data, art.arrays, art.meta, config=cfg, robot_urdf=robot_urdf,
        endoscope_config=endoscope_config)
    from ctendo_cli.kinematics.arm import robot_model_id

    payload["robot_model"] = robot_model_id(robot_urdf)
    for line in table:
        console.note(line)
    write_json(out, CALIBRATION, payload, manifest=manifest)
    console.result(str(out))


@calibrate_app.command(
    "image-map",
    no_args_is_help=True,
    help=(
        "Fit the image mapping K (paper eq. 5): pixels -> (x, y) mm on the plane gamma_p, a "
        "homography by normalised DLT with RANSAC outlier rejection, from image-points.json "
        "(schema ctendo.image_correspondences/1: image_px (N,2), plane_mm (N,2)). Writes "
        "image_map.json with the reprojection error in px and mm and the scale in mm/px.\n\n"
        "Example: ctendo calibrate image-map out/demo/calib/image-points.json --out "
        "out/demo/calib/image_map.json"
    ),
)
def image_map_cmd(
    points: Annotated[Path, typer.Argument(help="image-points.json (correspondences).",
                                           dir_okay=False)],
    out: Annotated[Path, typer.Option("--out", help="image_map.json to write.",
                                      dir_okay=False, rich_help_panel=_OUT)],
    ransac_threshold_px: Annotated[Optional[float], typer.Option(
        "--ransac-threshold-px", min=1e-6,
        help="Inlier threshold on the reprojection error, px.")] = None,
    seed: Annotated[int, typer.Option("--seed", help="RANSAC sampling seed.")] = 0,
) -> None:
    require_suffix(out, (".json",), "--out")
    require_file(points)
    from ctendo_cli.calibration.config import load_calibrate_config
    from ctendo_cli.calibration.image_map import run_image_map_calibration
    from ctendo_cli.io.artifacts import (IMAGE_CORRESPONDENCES, IMAGE_MAP, Manifest, read_json,
                                         write_json)

    cfg = load_calibrate_config({"ransac_threshold_px": ransac_threshold_px})
    doc = read_json(points, IMAGE_CORRESPONDENCES)
    manifest = Manifest.start("calibrate image-map", inputs=[points], config=cfg, seed=seed)
    payload = run_image_map_calibration(points, doc, config=cfg, seed=seed)
    console.note(f"image map: {payload['n_inliers']}/{payload['n_points']} inliers, "
                 f"reprojection RMSE {payload['reprojection_rmse_px']:.3f} px / "
                 f"{payload['plane_rmse_mm']:.3f} mm, {payload['mm_per_pixel']:.4f} mm/px")
    write_json(out, IMAGE_MAP, payload, manifest=manifest)
    console.result(str(out))


@simulate_app.command(
    "calib-data",
    no_args_is_help=True,
    help=(
        "Simulate the paper's Kinematics Verification experiment: the arm holds still, each "
        "endoscope joint is driven to its limits and back (then combined poses), and a stereo "
        "camera measures the base markers, the tip marker and the wrist-joint marker. The "
        "true plant has the paper's compensation (theta_rz 0.0597 rad, K_c 0.7255, 0.7255, "
        "0.3435, 0.7793), backlash hysteresis and Gaussian noise.\n\n"
        "Example: ctendo simulate calib-data --seed 0 --out out/demo/calib/calib-data.npz"
    ),
)
def simulate_calib_data_cmd(
    out: Annotated[Path, typer.Option("--out", help="calib-data.npz to write.", dir_okay=False,
                                      rich_help_panel=_OUT)],
    seed: Annotated[int, typer.Option("--seed", help="Random seed.")] = 0,
    noise_mm: Annotated[Optional[float], typer.Option(
        "--noise-mm", min=0.0, help="Camera noise per axis, mm (default 0.1).")] = None,
    hysteresis_deg: Annotated[Optional[float], typer.Option(
        "--hysteresis-deg", min=0.0, help="Backlash dead band per joint, deg (default 0.5).")
    ] = None,
    n_cycles: Annotated[Optional[int], typer.Option(
        "--n-cycles", min=1, max=limits.MAX_CALIB_CYCLES, help="Sweeps of each joint to its limits and back (default 5).")
    ] = None,
    n_combined: Annotated[Optional[int], typer.Option(
        "--n-combined", min=0, max=limits.MAX_CALIB_COMBINED, help="Extra poses moving all joints (default 40).")] = None,
    robot_urdf: RobotUrdf = None,
    endoscope_config: EndoConfig = None,
) -> None:
    require_suffix(out, (".npz",), "--out")
    from ctendo_cli.calibration.config import load_calibrate_config
    from ctendo_cli.io.artifacts import CALIB_DATA, Manifest, write_npz
    from ctendo_cli.kinematics.system import N_ARM, load_system
    from ctendo_cli.phantom.calib_sim import simulate_calib_data
    from ctendo_cli.phantom.setup import default_setup

    flags = {"noise_mm": noise_mm, "hysteresis_deg": hysteresis_deg, "n_cycles": n_cycles,
             "n_combined": n_combined}
    cfg = load_calibrate_config({"simulate": {k: v for k, v in flags.items() if v is not None}})
    system = load_system(robot_urdf=robot_urdf, endoscope_config=endoscope_config)
    setup = default_setup()
    manifest = Manifest.start("simulate calib-data", inputs=[robot_urdf, endoscope_config],
                              config=cfg.simulate, seed=seed, deterministic=True)
    arrays, meta = simulate_calib_data(system, setup.base_from_camera, setup.q_measure[:N_ARM],
                                       config=cfg.simulate, seed=seed)
    write_npz(out, CALIB_DATA, arrays, meta=meta, manifest=manifest)
    console.note(f"calib-data: {len(arrays['q_cmd'])} poses, noise {cfg.simulate.noise_mm} mm, "
                 f"hysteresis {cfg.simulate.hysteresis_deg} deg")
    console.result(str(out))
