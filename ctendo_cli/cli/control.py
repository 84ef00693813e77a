"""`ctendo run-control` (issue #7): closed-loop, CT-guided QP control of the arm + endoscope.

Glue only: parse flags -> read inputs (:mod:`ctendo_cli.control.inputs`) -> build the run
(:func:`ctendo_cli.control.session.prepare_run`) and the plant/imager (simulated bench in
:mod:`ctendo_cli.phantom.sim_plant`, or the TCP link) -> :func:`ctendo_cli.control.loop.run_loop`
-> :func:`ctendo_cli.control.session.summarise_run` -> write run.npz + run.json.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional, get_args

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import require_detect_method, require_file
from ctendo_cli.control.config import SolverName


class PlantKind(str, Enum):
    sim = "sim"
    tcp = "tcp"


class Feedback(str, Enum):
    image = "image"
    kinematic = "kinematic"


Solver = Enum("Solver", {name: name for name in get_args(SolverName)}, type=str)

_OUT = "Outputs"
_FAULTS = "Fault injection (sim plant)"
_HW = "Hardware (tcp plant)"


def _drop_none(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            v = _drop_none(v)
            if v:
                out[k] = v
        elif v is not None:
            out[k] = v
    return out


def parse_stuck(value: str | None) -> tuple[int, float] | None:
    """``J@T`` (joint 1..11, time s) -> (index 0..10, T); usage error when malformed."""
    if value is None:
        return None
    j, sep, t = value.partition("@")
    try:
        joint, at = int(j), float(t if sep else "0")
    except ValueError:
        raise typer.BadParameter("expected J@T, e.g. 4@10 (joint 1..11 at 10 s)",
                                 param_hint="--stuck-joint") from None
    if not 1 <= joint <= 11 or at < 0:
        raise typer.BadParameter("joint must be 1..11 and the time >= 0", param_hint="--stuck-joint")
    return joint - 1, at


@app.command(
    "run-control",
    no_args_is_help=True,
    help=(
        "Closed-loop, CT-guided control of the robotic flexible endoscope along the planned "
        "path (paper: Optimal Control Scheme, eq. 5-7): each tick a QP over the 11 joint "
        "velocities tracks the measured tip toward the current waypoint under distance "
        "(SDF velocity dampers), joint-limit, joint-speed and tip-speed constraints; tip "
        "feedback from simulated C-arm frames through detect-tip and the image map K, "
        "gated and predicted by a safety supervisor.\n\n"
        "Writes DIR/run.npz (per tick: time, q, q_dot, true/measured/estimated tip, target, "
        "min clearance, solve time, status) and DIR/run.json (summary, faults, detection "
        "statistics, status names). Prints run.json's path on stdout.\n\n"
        "Example: ctendo run-control --path out/demo/plan/path.json --cavity "
        "out/demo/segment/cavity.npz --ct out/demo/phantom/ct --frames "
        "out/demo/register/frames.json --calibration out/demo/calib/calibration.json "
        "--image-map out/demo/calib/image_map.json --seed 0 --out-dir out/demo/run"
    ),
)
def run_control_cmd(
    path: Annotated[Path, typer.Option("--path", help="path.json (ctendo.path/1).", dir_okay=False)],
    cavity: Annotated[Path, typer.Option("--cavity", help="cavity.npz (ctendo.cavity/1): the SDF.",
                                         dir_okay=False)],
    frames: Annotated[Path, typer.Option("--frames", help="frames.json (registration).",
                                         dir_okay=False)],
    out_dir: Annotated[Path, typer.Option("--out-dir", help="Folder for run.npz and run.json.",
                                          file_okay=False, rich_help_panel=_OUT)],
    ct: Annotated[Optional[Path], typer.Option(
        "--ct", help="CT (DICOM folder or NIfTI) for the simulated C-arm (image feedback).")] = None,
    calibration: Annotated[Optional[Path], typer.Option(
        "--calibration", help="calibration.json: compensation terms of the controller's model "
        "(without it the model is uncalibrated).", dir_okay=False)] = None,
    image_map: Annotated[Optional[Path], typer.Option(
        "--image-map", help="image_map.json: K, image -> plane (needed for image feedback).",
        dir_okay=False)] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seeds image noise and fault draws.")] = 0,
    plant_kind: Annotated[PlantKind, typer.Option(
        "--plant", help="sim (simulated bench) or tcp (real controllers over the line "
        "protocol).")] = PlantKind.sim,
    feedback_kind: Annotated[Feedback, typer.Option(
        "--feedback", help="image (C-arm frames, detect-tip, K) or kinematic (open loop on "
        "the model).")] = Feedback.image,
    solver_name: Annotated[Optional[Solver], typer.Option(
        "--solver", help="QP solver (default: configs/control.toml's, daqp).")] = None,
    uncalibrated: Annotated[bool, typer.Option(
        "--uncalibrated", help="Ignore --calibration: the controller's model has no compensation.")
    ] = False,
    max_time: Annotated[Optional[float], typer.Option("--max-time", min=0.01, max=limits.MAX_RUN_TIME_S,
                                                      help="Time limit of the run, s.")] = None,
    dt_ms: Annotated[Optional[float], typer.Option("--dt-ms", min=0.5, max=100.0,
                                                   help="Control tick, ms.")] = None,
    fps: Annotated[Optional[float], typer.Option("--fps", min=0.5, max=120.0,
                                                 help="Imaging frame rate.")] = None,
    latency_ms: Annotated[Optional[float], typer.Option("--latency-ms", min=0.0,
                                                        help="Imaging latency, ms.")] = None,
    detector: Annotated[Optional[str], typer.Option(
        "--detector", help="detect-tip method (default: configs/detect.toml's method, heatmap).")] = None,
    robot_urdf: Annotated[Optional[Path], typer.Option(
        "--robot-urdf", help="The arm's URDF (default: the built-in Rizon 4): the model the "
        "controller (and the simulated bench) uses; must be the one register and calibrate "
        "used.", dir_okay=False)] = None,
    allow_model_mismatch: Annotated[bool, typer.Option(
        "--allow-model-mismatch", help="Run even when frames.json or calibration.json were made "
        "with another robot model (a warning instead of exit 1).")] = False,
    dropout_rate: Annotated[Optional[float], typer.Option(
        "--dropout-rate", min=0.0, max=1.0, help="Fraction of frames with the tip covered.",
        rich_help_panel=_FAULTS)] = None,
    outlier_rate: Annotated[Optional[float], typer.Option(
        "--outlier-rate", min=0.0, max=1.0, help="Fraction of frames showing the scope displaced.",
        rich_help_panel=_FAULTS)] = None,
    frozen_rate: Annotated[Optional[float], typer.Option(
        "--frozen-rate", min=0.0, max=1.0, help="Fraction of frames repeating the previous image.",
        rich_help_panel=_FAULTS)] = None,
    latency_spike_ms: Annotated[Optional[float], typer.Option(
        "--latency-spike-ms", min=0.0, help="Extra latency of spiking frames, ms.",
        rich_help_panel=_FAULTS)] = None,
    latency_spike_rate: Annotated[Optional[float], typer.Option(
        "--latency-spike-rate", min=0.0, max=1.0, help="Fraction of frames that spike.",
        rich_help_panel=_FAULTS)] = None,
    stuck_joint: Annotated[Optional[str], typer.Option(
        "--stuck-joint", help="J@T: joint J (1..7 arm, 8..11 endoscope) sticks from T s.",
        rich_help_panel=_FAULTS)] = None,
    host: Annotated[Optional[str], typer.Option("--host", help="Robot server address.",
                                                rich_help_panel=_HW)] = None,
    port: Annotated[Optional[int], typer.Option("--port", min=1, max=65535, help="Robot server port.",
                                                rich_help_panel=_HW)] = None,
) -> None:
    from ctendo_cli.control.config import load_control_config
    from ctendo_cli.io.artifacts import require_outputs_free

    require_outputs_free(out_dir / "run.npz", out_dir / "run.json", folders=(out_dir,))
    from ctendo_cli.control.inputs import load_inputs
    from ctendo_cli.errors import CtendoError

    plant, feedback = plant_kind.value, feedback_kind.value
    solver = solver_name.value if solver_name is not None else None
    require_detect_method(detector, "--detector")
    stuck = parse_stuck(stuck_joint)
    for p in (path, cavity, frames, calibration, image_map):
        if p is not None:
            require_file(p)
    if feedback == "image":
        if image_map is None:
            raise typer.BadParameter("image feedback needs --image-map (or use --feedback "
                                     "kinematic)", param_hint="--image-map")
        if ct is None:
            raise typer.BadParameter("image feedback needs --ct for the simulated C-arm",
                                     param_hint="--ct")
        if not ct.exists():
            raise CtendoError("CT not found", ct)
    cfg = load_control_config(_drop_none({
        "max_time_s": max_time,
        "qp": {"solver": solver, "dt_s": None if dt_ms is None else dt_ms / 1000.0},
        "sim": {"fps": fps, "latency_s": None if latency_ms is None else latency_ms / 1000.0,
                "dropout_rate": dropout_rate, "outlier_rate": outlier_rate,
                "frozen_rate": frozen_rate, "latency_spike_ms": latency_spike_ms,
                "latency_spike_rate": latency_spike_rate,
                "stuck_joint": None if stuck is None else stuck[0],
                "stuck_at_s": None if stuck is None else stuck[1]},
        "tcp": {"host": host, "port": port},
    }))
    inputs = load_inputs(path=path, cavity=cavity, frames_json=frames, calibration=calibration,
                         image_map=image_map, uncalibrated=uncalibrated)
    from ctendo_cli.io.artifacts import load_json_file
    from ctendo_cli.kinematics.arm import check_robot_model, robot_model_id

    used_model = robot_model_id(robot_urdf)
    for f, what in ((frames, "the registration"), (calibration, "the calibration")):
        if f is not None and not (what == "the calibration" and uncalibrated):
            note = check_robot_model(used_model, load_json_file(f).get("robot_model"), f, what=what,
                                     allow_mismatch=allow_model_mismatch)
            if note:
                console.warn(note)
    if uncalibrated and calibration is not None:
        console.note("--uncalibrated: ignoring the compensation terms in --calibration")
    from ctendo_cli.control.inputs import margin_shortfall

    shortfall = margin_shortfall(inputs.registration_tre_mm, cfg.qp)
    if shortfall:
        console.warn(shortfall)
    ct_volume = None
    if feedback == "image" and plant == "sim":
        from ctendo_cli.io.dicom import read_ct

        with console.status("reading the CT"):
            ct_volume = read_ct(ct)
    from ctendo_cli.runs.closed_loop import run_session

    arrays, meta, summary = run_session(
        inputs, cfg, plant=plant, feedback=feedback, seed=seed, ct=ct_volume,
        detect_method=detector, robot_urdf=robot_urdf,
        progress=lambda r: console.track(r, "run-control", total=len(r)))
    _write(out_dir, arrays, meta, summary, cfg, seed, inputs.sources + ([ct] if ct else []))


def _write(out_dir: Path, arrays: dict, meta: dict, summary: dict, cfg, seed: int,
           sources: list) -> None:
    from ctendo_cli.io.artifacts import RUN, RUN_SUMMARY, Manifest, StagedOutputs, write_json, \
        write_npz

    manifest = Manifest.start("run-control", inputs=sources, config=cfg, seed=seed)
    summary = {**summary, "config": cfg.model_dump()}
    with StagedOutputs() as out:
        write_npz(out.path(out_dir / "run.npz"), RUN, arrays, meta=meta, manifest=manifest)
        write_json(out.path(out_dir / "run.json"), RUN_SUMMARY, summary, manifest=manifest,
                   nan_as_null=True)
    s = summary
    link = s.get("link") or {}
    if link.get("failure"):
        from ctendo_cli.errors import CtendoError

        raise CtendoError(f"robot link stopped the run after {s['ticks']} ticks: {link['failure']}"
                          f" ({'STOP sent' if link['stop_sent'] else 'link gone, STOP not sent'}); "
                          "the ticks so far are in run.json / run.npz", out_dir / "run.json")
    ttt = s["time_to_target_s"]
    console.note(
        f"{'reached' if s['reached'] else 'did not reach'} the target "
        f"({s['final_status']}) in {s['duration_s']:.1f} s"
        + (f" (paper: {s['paper']['time_to_target_s']:.0f} s)" if ttt is not None else "")
        + f"; final error {s['final_error_mm']:.2f} mm; waypoint RMSE "
        f"{s['waypoint_rmse_mm']:.2f} mm (paper: {s['paper']['waypoint_rmse_mm']} mm)")
    mc = s["min_clearance_mm"]
    console.note(f"min clearance {mc:.2f} mm (d_o {s['d_o_mm']} mm), "
                 f"{s['clearance_violation_ticks']} clearance and "
                 f"{s['joint_limit_violation_ticks']} joint-limit violation ticks"
                 if mc is not None else "min clearance: none measured")
    d = s["detection"]
    if d["frames"]:
        console.note(f"frames {d['frames']} ({d['method']} detector): accepted {d['accepted']}, "
                     f"not found {d['not_found']}, "
                     f"outliers gated {d['outliers']}, frozen {d['frozen']}, stale {d['stale']}")
    tt = s["tick_time"]
    if tt:
        console.note(f"control tick ({s['solver']}): median {tt['median_ms']:.3f} ms, "
                     f"p99 {tt['p99_ms']:.3f} ms")
    if not s["success"]:
        console.warn(f"run did not succeed: {s['final_status']} {s['message']}".rstrip())
    console.result(str(out_dir / "run.json"))
