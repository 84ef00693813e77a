"""Layers point one way (README, "Layout"): nothing imports the CLI; the simulators do not
import the controller they serve; the ground floor (io, frames, devices, errors, config)
imports no stage; the run wiring (runs/) is imported by no stage or simulator. Imports inside
functions count too."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "ctendo_cli"
GROUND = ("io", "frames", "devices", "errors", "config")
STAGES = ("segmentation", "landmarks", "planning", "registration", "calibration", "kinematics",
          "vision", "control")


def _imports() -> dict[str, set[str]]:
    out = {}
    for f in PKG.rglob("*.py"):
        mod = ".".join(f.relative_to(PKG.parent).with_suffix("").parts)
        names = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
        out[mod] = {n for n in names if n.startswith("ctendo_cli")}
    return out


def _part(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_nothing_imports_the_cli():
    bad = [(m, i) for m, imps in _imports().items() if _part(m) != "cli"
           for i in imps if _part(i) == "cli"]
    assert not bad


def test_simulators_do_not_import_the_controller_or_the_runs():
    bad = [(m, i) for m, imps in _imports().items() if _part(m) == "phantom"
           for i in imps if _part(i) in ("control", "runs", "cli")]
    assert not bad


def test_ground_floor_imports_no_stage():
    bad = [(m, i) for m, imps in _imports().items() if _part(m) in GROUND
           for i in imps if _part(i) not in GROUND + ("",)]
    assert not bad


def test_stages_do_not_import_the_run_wiring():
    bad = [(m, i) for m, imps in _imports().items() if _part(m) in STAGES + ("phantom",)
           for i in imps if _part(i) in ("runs", "sweep")]
    assert not bad
