"""`ctendo segment-ct`: the endoscope's air cavity from a CT (issue #2)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli.app import app


@app.command(
    "segment-ct",
    no_args_is_help=True,
    help=(
        "Segment the air cavity an endoscope can use (nasal passage, ostium, sinus) from a "
        "CT DICOM series folder or a .nii/.nii.gz file.\n\n"
        "Outputs in --out-dir: cavity.npz (mask, signed distance field in mm, ijk_to_lps; "
        "cropped to the cavity), walls.ply (wall points; walls.vtk: the same as a Slicer model), "
        "cavity_mesh.ply (marching cubes), "
        "segment.json (volumes in mL, timing). All CT-LPS mm.\n\n"
        "Example: ctendo segment-ct out/demo/phantom/ct --landmarks "
        "out/demo/phantom/landmarks.mrk.json --out-dir out/demo/segment"
    ),
)
def segment_cmd(
    ct: Annotated[Path, typer.Argument(help="DICOM series folder or .nii/.nii.gz file.")],
    out_dir: Annotated[Path, typer.Option("--out-dir", file_okay=False,
                                          help="Folder for the outputs.",
                                          rich_help_panel="Outputs")],
    landmarks: Annotated[Optional[Path], typer.Option(
        "--landmarks", dir_okay=False,
        help="Slicer markups with a 'nostril' point (seed); 'ostium'/'target' are checked.")] = None,
    threshold_hu: Annotated[Optional[float], typer.Option(
        "--threshold-hu", min=-1200, max=0, help="Air below this HU (default -400).")] = None,
    series: Annotated[Optional[str], typer.Option(
        "--series", help="SeriesInstanceUID to read when the folder holds several.")] = None,
) -> None:
    from ctendo_cli.io.artifacts import require_outputs_free
    from ctendo_cli.segmentation.stage import run_segment

    require_outputs_free(*(out_dir / n for n in ("cavity.npz", "segment.json", "walls.ply",
                                                  "walls.vtk", "cavity_mesh.ply")), folders=(out_dir,))

    cfg_over = {"threshold_hu": threshold_hu}
    out = run_segment(ct, out_dir, landmarks_path=landmarks, series_uid=series,
                      overrides=cfg_over, progress=console.track, status=console.status,
                      note=console.note, warn=console.warn)
    console.result(str(out["segment_json"]))
