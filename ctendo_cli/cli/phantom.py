"""`ctendo phantom`: a seeded synthetic sinonasal CT with ground truth (issue #2)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app


@app.command(
    "phantom",
    no_args_is_help=True,
    help=(
        "Write a synthetic sinonasal CT (patient's left nasal passage, ostium and maxillary "
        "sinus) as a DICOM series, with its landmarks and ground-truth labels.\n\n"
        "Outputs in --out-dir: ct/ (one CT file per slice), landmarks.mrk.json (Slicer "
        "Fiducials nostril, ostium, target; LPS), truth.npz (labels 0 outside, 1 cavity, "
        "2 soft tissue, 3 bone, 4 polyp), phantom.json (parameters, volumes, route check).\n\n"
        "Example: ctendo phantom --seed 0 --out-dir out/demo/phantom"
    ),
)
def phantom_cmd(
    out_dir: Annotated[Path, typer.Option("--out-dir", help="Folder for ct/, landmarks, truth.",
                                          file_okay=False, rich_help_panel="Outputs")],
    seed: Annotated[int, typer.Option("--seed", min=0, help="Anatomy and noise seed.")] = 0,
    spacing: Annotated[Optional[float], typer.Option(
        "--spacing", min=0.1, max=2.0, help="Isotropic voxel size, mm (default 0.6).")] = None,
    size: Annotated[Optional[tuple[int, int, int]], typer.Option(
        "--size", help="Voxels NI NJ NK (default: the anatomy box); larger widens the field "
        "of view.")] = None,
    ostium_diameter: Annotated[Optional[float], typer.Option(
        "--ostium-diameter", min=1.0, max=12.0,
        help="Fix the ostium diameter, mm (default: drawn from 6-7 mm).")] = None,
    polyps: Annotated[Optional[int], typer.Option("--polyps", min=0, max=8,
                                                  help="Polyps on the sinus wall.")] = None,
    block_ostium: Annotated[bool, typer.Option(
        "--block-ostium", help="Close the ostium with soft tissue (no route exists).")] = False,
) -> None:
    from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
    from ctendo_cli.phantom.ct_phantom_io import save_phantom

    if size is not None and any(v is None for v in size):
        size = None
    if size is not None:
        if any(not 8 <= v <= limits.MAX_VOXELS_PER_AXIS for v in size):
            raise typer.BadParameter(f"each of NI NJ NK must be 8..{limits.MAX_VOXELS_PER_AXIS} voxels",
                                     param_hint="--size")
        # labels, HU, the distance fields of the anatomy and the slices being written
        limits.require_memory("--size", 40.0 * size[0] * size[1] * size[2],
                              f"a {size[0]}x{size[1]}x{size[2]} voxel phantom")
    overrides = {"spacing_mm": spacing, "size": size, "polyps": polyps,
                 "ostium_diameter_mm": None if ostium_diameter is None
                 else (ostium_diameter, ostium_diameter),
                 "block_ostium": True if block_ostium else None}
    cfg = load_phantom_config(overrides)
    with console.status("building the anatomy"):
        ph = make_phantom(seed, cfg)
    written = save_phantom(out_dir, ph, seed=seed, config=cfg,
                           progress=lambda it: console.track(it, "writing DICOM slices"))
    a = ph.anatomy
    console.note(f"phantom seed {seed}: {a.labels.shape[2]}x{a.labels.shape[1]}x"
                 f"{a.labels.shape[0]} voxels at {a.spacing_mm} mm, cavity "
                 f"{a.volumes_ml()['cavity']:.1f} mL, ostium {a.params.ostium_diameter:.2f} mm"
                 + (" (blocked)" if a.params.blocked else ""))
    console.result(str(written["phantom_json"]))
