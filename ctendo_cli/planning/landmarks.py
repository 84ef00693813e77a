"""Read the nostril / ostium / target landmarks a user placed (3D Slicer or plain JSON).

Accepted files (all converted to CT-LPS mm):

- Slicer Markups JSON (``.mrk.json``): every control point of every markup, by label; the
  markup's ``coordinateSystem`` (LPS, Slicer's default, or RAS) is honoured;
- ctendo's own JSON: a ``path.json`` (its ``landmarks_lps``), or an object
  ``{"coordinateSystem": "LPS" | "RAS", "points": {label: [x, y, z]}}``, or simply
  ``{label: [x, y, z]}`` (LPS).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import finite_array, load_json_file
from ctendo_cli.io.slicer import read_labelled_points


def read_landmarks(path: str | Path) -> dict[str, np.ndarray]:
    """{label: (3,) CT-LPS mm} from a landmarks file; raises :class:`CtendoError` naming it."""
    path = Path(path)
    doc = load_json_file(path)
    if isinstance(doc, dict) and "markups" in doc:
        return read_labelled_points(path)
    if not isinstance(doc, dict):
        raise CtendoError("expected Slicer Markups JSON or an object of labelled points", path)
    system = "LPS"
    if "landmarks_lps" in doc:
        points = doc["landmarks_lps"]
    elif "points" in doc:
        points = doc["points"]
        system = str(doc.get("coordinateSystem", "LPS")).upper()
    else:
        points = {k: v for k, v in doc.items() if k not in ("schema", "manifest", "coordinateSystem")}
        system = str(doc.get("coordinateSystem", "LPS")).upper()
    if system not in ("LPS", "RAS"):
        raise CtendoError(f"unknown coordinateSystem {system!r} (expected LPS or RAS)", path)
    if not isinstance(points, dict) or not points:
        raise CtendoError("no labelled points found", path)
    out = {}
    for label, value in points.items():
        p = finite_array(path, f"landmark {label!r}", value, shape=(3,))
        out[str(label)] = frames.ras_to_lps(p[None])[0] if system == "RAS" else p
    return out
