"""`ctendo register` and `ctendo simulate markers` (issue #5): marker-based systems registration.

Glue only: parse flags -> read files -> :func:`ctendo_cli.registration.bench.register_bench` /
:func:`ctendo_cli.phantom.marker_sim.simulate_markers` -> write files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app, simulate_app
from ctendo_cli.cli.common import require_file, require_suffix
from ctendo_cli.errors import CtendoError

_OUT = "Outputs"


def _path_points(path_json: Path):
    """Targets {nostril, ostium, target} and the path, phantom frame, plus ct_from_phantom."""
    from ctendo_cli.planning.path_io import load_path
    from ctendo_cli.registration.bench import phantom_points_from_path

    planned = load_path(path_json)
    return phantom_points_from_path(planned.waypoints_plane, planned.ct_from_plane,
                                    planned.landmarks_lps)


@app.command(
    "register",
    no_args_is_help=True,
    help=(
        "Register the C-arm, phantom and endoscope frames from stereo-camera marker "
        "measurements and unify them on the robot base (paper: Systems Registration).\n\n"
        "Writes DIR/frames.json (every transform by from/to name, FRE per body, rejected "
        "markers, FLE, predicted TRE at the target and along the path, image-plane angle) and "
        "one ITK DIR/<to>_from_<from>.tfm per transform for 3D Slicer (LPS; the file holds the "
        "inverse, ITK's resampling direction).\n\n"
        "Example: ctendo register out/demo/register/markers.json --path "
        "out/demo/plan/path.json --out-dir out/demo/register"
    ),
)
def register_cmd(
    markers: Annotated[Path, typer.Argument(help="markers.json (schema ctendo.markers/1).",
                                            dir_okay=False)],
    out_dir: Annotated[Path, typer.Option("--out-dir", help="Folder for frames.json and *.tfm.",
                                          file_okay=False, rich_help_panel=_OUT)],
    path: Annotated[Optional[Path], typer.Option(
        "--path", help="path.json: TRE at its target and along it; adds the ct frame.",
        dir_okay=False)] = None,
    fle_mm: Annotated[Optional[float], typer.Option(
        "--fle-mm", min=0.0,
        help="Known FLE of one camera frame (RMS 3-D, mm); default: estimated from residuals.")
    ] = None,
    outlier_threshold_mm: Annotated[Optional[float], typer.Option(
        "--outlier-threshold-mm", min=0.0,
        help="Leave-one-out residual above which a marker is dropped (mm).")] = None,
    no_reject: Annotated[bool, typer.Option("--no-reject",
                                            help="Keep every marker (no outlier rejection).")
                         ] = False,
    robot_urdf: Annotated[Optional[Path], typer.Option(
        "--robot-urdf", help="Robot URDF for base_from_endo (default: the Rizon 4 model).",
        dir_okay=False)] = None,
    endoscope_config: Annotated[Optional[Path], typer.Option(
        "--endoscope-config", help="Endoscope TOML (default configs/endoscope.toml).",
        dir_okay=False)] = None,
) -> None:
    from ctendo_cli.io.artifacts import FRAMES, MARKERS, Manifest, StagedOutputs, read_json, \
        write_json
    from ctendo_cli.io.slicer import write_itk_tfm
    from ctendo_cli.registration.bench import register_bench
    from ctendo_cli.registration.config import load_register_config
    from ctendo_cli.registration.markers import parse_markers

    require_file(markers)
    if path is not None:
        require_file(path)
    cfg = load_register_config({"fle_mm": fle_mm, "outlier_threshold_mm": outlier_threshold_mm,
                                "reject_outliers": False if no_reject else None})
    ms = parse_markers(read_json(markers, MARKERS), markers,
                       collinear_tol_mm=cfg.collinear_tol_mm)
    targets, path_pts, ct_from_phantom = (ms.targets_phantom or None), None, None
    if path is not None:
        targets, path_pts, ct_from_phantom = _path_points(path)
    source = "markers.json"
    base_from_endo, base_from_flange = ms.base_from_endo, None
    if base_from_endo is None or "flange" in ms.bodies:
        from ctendo_cli.kinematics.system import load_system

        system = load_system(robot_urdf=robot_urdf, endoscope_config=endoscope_config)
        if base_from_endo is None:
            base_from_endo = system.base_from_endo(ms.q_measured)
            source = "kinematics at q_measured"
        base_from_flange = system.base_from_flange(ms.q_measured)
    reg = register_bench(ms, base_from_endo, config=cfg, targets_phantom=targets,
                         path_phantom=path_pts, ct_from_phantom=ct_from_phantom,
                         base_from_flange=base_from_flange)
    c = reg.cross_check or {}
    if c.get("expected_rms_at_markers_mm") and \
            c["rms_at_markers_mm"] > cfg.cross_check_fail_factor * c["expected_rms_at_markers_mm"]:
        raise CtendoError(f"cross-check failed: base_from_camera through the endoscope's kinematics "
                          f"and from the {c['frame']} target differ by {c['rms_at_markers_mm']:.2f} mm "
                          f"at its markers, {c['rms_at_markers_mm'] / c['expected_rms_at_markers_mm']:.0f}"
                          f" x the expected (limit [register] cross_check_fail_factor = "
                          f"{cfg.cross_check_fail_factor:g}): check --robot-urdf, q_measured and the "
                          "target's model; nothing written", markers)
    payload = reg.payload()
    payload["base_from_endo_source"] = source
    from ctendo_cli.kinematics.arm import robot_model_id

    payload["robot_model"] = robot_model_id(robot_urdf)
    manifest = Manifest.start("register", inputs=[markers, path, robot_urdf, endoscope_config],
                              config=cfg)
    frames_json = out_dir / "frames.json"
    with StagedOutputs() as out:
        tfm_names = []
        for t in reg.graph.transforms:
            name = f"{t.name}.tfm"
            write_itk_tfm(out.path(out_dir / name), t.matrix,
                          description=f"ctendo register: {t.name} (point mapping {t.from_frame} "
                                      f"-> {t.to_frame}, LPS mm); file holds its inverse "
                                      "(ITK resampling direction)")
            tfm_names.append(name)
        payload["tfm_files"] = tfm_names
        write_json(out.path(frames_json), FRAMES, payload, manifest=manifest)
    _summary(reg)
    console.result(str(frames_json))


def _summary(reg) -> None:
    for frame, b in reg.bodies.items():
        rej = ", ".join(b.body.ids[r.index] for r in b.rejected)
        console.note(f"{frame}: {len(b.kept)} markers, FRE {b.fre_rms_mm:.3f} mm"
                     + (f", dropped {rej}" if rej else ""))
    fle = reg.fle
    console.note(f"FLE {fle['used_mm']:.3f} mm ({fle['source']})")
    tre = reg.tre["base_from_phantom"]
    for name, t in tre["targets"].items():
        console.note(f"predicted TRE base_from_phantom at {name}: {t['rms_mm']:.3f} mm RMS")
    if "path" in tre:
        console.note(f"predicted TRE along the path: max {tre['path']['max_rms_mm']:.3f} mm RMS")
    console.note(f"image plane vs gamma_p: {reg.plane['image_plane_angle_deg']:.3f} deg")
    if reg.cross_check and "rotation_deg" in reg.cross_check:
        c = reg.cross_check
        console.note(f"cross-check base_from_camera ({c['frame']} target): "
                     f"{c['rotation_deg']:.3f} deg, {c['rms_at_markers_mm']:.3f} mm at its markers "
                     f"(expected {c['expected_rms_at_markers_mm']:.3f} mm RMS)")
    for w in reg.extra["warnings"]:
        console.warn(w)


@simulate_app.command(
    "markers",
    help=(
        "Simulate the stereo camera's marker measurements of the default bench "
        "(configs/setup.toml) with known truth: C-arm, phantom, endoscope and a robot-base "
        "target, a static error per marker plus jitter per frame (averaged over the frames), optional displaced markers.\n\n"
        "Example: ctendo simulate markers --path out/demo/plan/path.json --seed 0 --out "
        "out/demo/register/markers.json"
    ),
)
def simulate_markers_cmd(
    out: Annotated[Path, typer.Option("--out", help="markers.json to write.", dir_okay=False,
                                      rich_help_panel=_OUT)],
    path: Annotated[Optional[Path], typer.Option(
        "--path", help="path.json: its landmarks are stored as TRE targets in the file.",
        dir_okay=False)] = None,
    seed: Annotated[int, typer.Option("--seed", help="Noise seed.")] = 0,
    fle_mm: Annotated[Optional[float], typer.Option(
        "--fle-mm", min=0.0, help="Jitter per frame, RMS 3-D length, mm (default 0.25).")] = None,
    fle_static_mm: Annotated[Optional[float], typer.Option(
        "--fle-static-mm", min=0.0,
        help="Static error per marker over the capture, RMS 3-D, mm (default 0.1).")] = None,
    n_frames: Annotated[Optional[int], typer.Option(
        "--frames", min=1, max=limits.MAX_MARKER_FRAMES, help="Repeated measurements per marker, averaged (default 30).")] = None,
    outlier: Annotated[Optional[list[str]], typer.Option(
        "--outlier", help="Displace a marker: BODY:ID:MM, e.g. endo:E2:5 (repeatable).")
    ] = None,
    base_target: Annotated[Optional[bool], typer.Option(
        "--base-target/--no-base-target", help="Include the robot-base marker plate.")] = None,
    robot_urdf: Annotated[Optional[Path], typer.Option(
        "--robot-urdf", help="Robot URDF for the true base_from_endo.", dir_okay=False)] = None,
) -> None:
    from ctendo_cli.io.artifacts import MARKERS, Manifest, write_json
    from ctendo_cli.phantom.marker_sim import Outlier, simulate_default_bench
    from ctendo_cli.phantom.setup import load_setup_config
    from ctendo_cli.registration.config import load_register_config

    require_suffix(out, (".json",), "--out")
    try:
        outliers = [Outlier.parse(o) for o in (outlier or [])]
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--outlier") from None
    if path is not None:
        require_file(path)
    over = {"fle_mm": fle_mm, "fle_static_mm": fle_static_mm, "frames": n_frames,
            "base_target": base_target}
    sim = load_register_config({"simulate": {k: v for k, v in over.items() if v is not None}}
                               ).simulate
    try:
        payload, _ = simulate_default_bench(config=sim, seed=seed, outliers=outliers,
                                            robot_urdf=robot_urdf)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--outlier") from None
    if path is not None:
        targets, _, _ = _path_points(path)
        payload["targets_phantom_mm"] = targets
    manifest = Manifest.start("simulate markers", inputs=[path, robot_urdf],
                              config={"simulate": sim, "setup": load_setup_config()}, seed=seed,
                              deterministic=True)
    write_json(out, MARKERS, payload, manifest=manifest)
    console.note(f"markers of {len(payload['bodies'])} bodies, FLE {sim.fle_mm} mm per frame "
                 f"+ {sim.fle_static_mm} mm static, {sim.frames} frame(s)" + (f", outliers {[o.marker_id for o in outliers]}"
                                             if outliers else ""))
    console.result(str(out))

