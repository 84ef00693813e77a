"""The landmarks stage: cavity.npz in, landmarks.mrk.json (Slicer) and landmarks.json out."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import LANDMARKS, Manifest, StagedOutputs, write_json
from ctendo_cli.segmentation.cavity_io import read_cavity
from ctendo_cli.landmarks.config import LandmarksConfig
from ctendo_cli.landmarks.propose import LABELS, LandmarkProposal, propose_landmarks


def report_path(out_mrk: Path) -> Path:
    """landmarks.json beside ``out_mrk`` (``.../landmarks.mrk.json``)."""
    return out_mrk.with_name(out_mrk.name[: -len(".mrk.json")] + ".json")


def read_openings(cavity, path: Path) -> list[dict[str, Any]]:
    """The cavity's openings at the skin from its meta (segment-ct records them)."""
    openings = cavity.meta.get("openings")
    if openings is None:
        raise CtendoError("no record of where the cavity opens at the skin (a cavity.npz from an "
                          "older segment-ct): run segment-ct again", path)
    if not isinstance(openings, list) or not all(
            isinstance(o, dict) and {"centre_lps", "outward_lps", "area_mm2"} <= set(o) for o in openings):
        raise CtendoError("meta 'openings' is not a list of openings (centre_lps, outward_lps, "
                          "area_mm2)", path)
    return openings


def run_landmarks(cavity_path: str | Path, out_mrk: str | Path, *, config: LandmarksConfig,
                  required_clearance_mm: float, reference: dict[str, np.ndarray] | None = None,
                  inputs: list | None = None) -> tuple[LandmarkProposal, dict[str, float]]:
    """Propose the landmarks of ``cavity_path`` and write ``out_mrk`` and its report (both or
    neither). ``reference``: landmarks to compare with (their distances go in the report).
    Returns the proposal and those distances (mm)."""
    cavity_path, out_mrk = Path(cavity_path), Path(out_mrk)
    cav = read_cavity(cavity_path)
    openings = read_openings(cav, cavity_path)
    prop = propose_landmarks(cav["sdf_mm"], cav["ijk_to_lps"], openings, config=config,
                             required_clearance_mm=required_clearance_mm)
    distances = {k: float(np.linalg.norm(prop.points_lps[k] - reference[k]))
                 for k in LABELS if reference and k in reference}
    from ctendo_cli.io.slicer import write_fiducials

    manifest = Manifest.start("landmarks", inputs=[cavity_path, *(inputs or [])], config=config)
    report = {"landmarks_lps": {k: v.tolist() for k, v in prop.points_lps.items()},
              "confidence": prop.confidence, "clearance_mm": prop.clearance_mm,
              "ostium_diameter_mm": prop.ostium_diameter_mm, "descriptions": prop.descriptions,
              "frame": "ct-lps", "units": "mm", "route_lps": prop.route_lps.tolist(),
              "distance_to_reference_mm": distances, **prop.info}
    with StagedOutputs() as staged:
        write_fiducials(staged.path(out_mrk), prop.points_lps, name="proposed landmarks",
                        descriptions=prop.descriptions,
                        description=f"ctendo landmarks ({config.side} side, target rule "
                                    f"{config.target_rule}); check and drag in Slicer before plan")
        write_json(staged.path(report_path(out_mrk)), LANDMARKS, report, manifest=manifest)
    return prop, distances
