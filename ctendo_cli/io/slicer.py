"""3D Slicer interchange: Markups JSON (``.mrk.json``) and ITK text transforms (``.tfm``).

Markups: we always write ``coordinateSystem: "LPS"`` (DICOM patient coordinates, mm) and
read both LPS and RAS (Slicer's default is LPS when the field is missing; RAS is converted
by negating x and y). Slicer re-splines a ``Curve`` it loads, so paths are written densely.

ITK transforms are stored in LPS and in the *resampling* direction (fixed -> moving, Slicer's
"from parent"). For a point-mapping transform ``a_from_b`` (p_a = a_from_b p_b) loaded into
Slicer under the node of frame ``b`` with parent ``a``, Slicer's "to parent" is a_from_b and the
file must hold its inverse, ``b_from_a``. :func:`write_itk_tfm` takes the point-mapping matrix
and writes that inverse; :func:`read_itk_tfm` returns the point-mapping matrix again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import atomic_path, finite_array, load_json_file

MARKUPS_SCHEMA_URL = ("https://raw.githubusercontent.com/Slicer/Slicer/main/Modules/Loadable/"
                      "Markups/Resources/Schema/markups-schema-v1.0.3.json#")


def _control_points(labels: list[str], points_lps: np.ndarray,
                    descriptions: list[str] | None = None) -> list[dict[str, Any]]:
    descriptions = descriptions or [""] * len(labels)
    return [
        {
            "id": str(i + 1),
            "label": label,
            "description": text,
            "associatedNodeID": "",
            "position": [float(x) for x in p],
            "orientation": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0],
            "selected": True,
            "locked": False,
            "visibility": True,
            "positionStatus": "defined",
        }
        for i, (label, p, text) in enumerate(zip(labels, points_lps, descriptions))
    ]


def markups_document(markup_type: str, name: str, labels: list[str], points_lps: np.ndarray,
                     *, color: tuple[float, float, float] = (1.0, 0.5, 0.0),
                     description: str = "", point_descriptions: list[str] | None = None
                     ) -> dict[str, Any]:
    """A Slicer Markups JSON document holding one markup of ``markup_type`` (LPS, mm);
    ``point_descriptions``: one text per control point (Slicer shows it in the Markups module)."""
    pts = np.asarray(points_lps, dtype=float).reshape(-1, 3)
    if len(labels) != len(pts):
        raise ValueError("one label per point")
    return {
        "@schema": MARKUPS_SCHEMA_URL,
        "markups": [
            {
                "type": markup_type,
                "name": name,
                "description": description,
                "coordinateSystem": "LPS",
                "coordinateUnits": "mm",
                "locked": False,
                "labelFormat": "%N-%d",
                "controlPoints": _control_points(labels, pts, point_descriptions),
                "measurements": [],
                "display": {"color": list(color), "selectedColor": list(color), "opacity": 1.0,
                            "visibility": True},
            }
        ],
    }


def write_fiducials(path: str | Path, labelled_points_lps: dict[str, np.ndarray], *,
                    name: str = "landmarks", descriptions: dict[str, str] | None = None,
                    description: str = "") -> Path:
    """Write named points (each (3,) CT-LPS mm) as one Slicer Fiducial markup, atomically;
    ``descriptions``: {label: text} for the control points, ``description`` for the markup."""
    labels = list(labelled_points_lps)
    pts = np.array([labelled_points_lps[k] for k in labels], dtype=float)
    texts = [(descriptions or {}).get(k, "") for k in labels]
    doc = markups_document("Fiducial", name, labels, pts, description=description,
                           point_descriptions=texts)
    return _write_doc(path, doc)


def write_curve(path: str | Path, points_lps: np.ndarray, *, name: str = "path",
                label_prefix: str = "wp") -> Path:
    """Write a polyline (N, 3) CT-LPS mm as a Slicer Curve markup, atomically."""
    pts = np.asarray(points_lps, dtype=float).reshape(-1, 3)
    labels = [f"{label_prefix}-{i}" for i in range(len(pts))]
    doc = markups_document("Curve", name, labels, pts, color=(0.1, 0.8, 0.2))
    return _write_doc(path, doc)


def _write_doc(path: str | Path, doc: dict[str, Any]) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return Path(path)


def read_markups(path: str | Path) -> list[dict[str, Any]]:
    """Read every markup of a ``.mrk.json`` file.

    Returns a list of ``{"type", "name", "labels": [str], "points_lps": (N, 3)}``, with
    RAS files converted to LPS. Raises :class:`CtendoError` for files that are not Markups
    JSON, unknown coordinate systems or units, and non-finite positions.
    """
    path = Path(path)
    doc = load_json_file(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("markups"), list):
        raise CtendoError("not a Slicer Markups JSON file (no 'markups' list)", path)
    out = []
    for m in doc["markups"]:
        if not isinstance(m, dict):
            raise CtendoError("a markup is not a JSON object", path)
        system = str(m.get("coordinateSystem", "LPS")).upper()
        if system not in ("LPS", "RAS"):
            raise CtendoError(f"unknown coordinateSystem {system!r} (expected LPS or RAS)", path)
        units = str(m.get("coordinateUnits", "mm"))
        if units != "mm":
            raise CtendoError(f"coordinateUnits {units!r} not supported (expected mm)", path)
        labels, pts = [], []
        cps = m.get("controlPoints", [])
        if not isinstance(cps, list) or not all(isinstance(cp, dict) for cp in cps):
            raise CtendoError("controlPoints is not a list of points", path)
        for i, cp in enumerate(cps):
            pos = cp.get("position")
            if not isinstance(pos, list) or len(pos) != 3:
                raise CtendoError(f"control point {cp.get('label', i)!r} has no 3-D position", path)
            p = finite_array(path, f"control point {cp.get('label', i)!r} position", pos, shape=(3,))
            labels.append(str(cp.get("label", f"{i}")))
            pts.append(p)
        arr = np.array(pts, dtype=float).reshape(-1, 3)
        if system == "RAS":
            arr = frames.ras_to_lps(arr)
        out.append({"type": m.get("type"), "name": m.get("name", ""), "labels": labels,
                    "points_lps": arr})
    return out


def read_labelled_points(path: str | Path) -> dict[str, np.ndarray]:
    """All control points of all markups of a file as ``{label: (3,) LPS mm}``.

    Raises :class:`CtendoError` on a duplicate label (which point is meant would be a guess).
    """
    result: dict[str, np.ndarray] = {}
    for m in read_markups(path):
        for label, p in zip(m["labels"], m["points_lps"]):
            if label in result:
                raise CtendoError(f"label {label!r} appears more than once", path)
            result[label] = p
    return result


# --------------------------------------------------------------------------- ITK transforms

def write_itk_tfm(path: str | Path, a_from_b: np.ndarray, *, description: str = "") -> Path:
    """Write the point-mapping rigid transform ``a_from_b`` (LPS mm) as an ITK text transform.

    The file holds ``inv(a_from_b)`` (ITK's resampling direction) as
    ``AffineTransform_double_3_3`` with a zero centre, so that Slicer shows ``a_from_b`` as
    the node's "to parent" transform when the node of frame ``b`` sits under ``a``.
    """
    T = np.asarray(a_from_b, dtype=float)
    if not frames.is_rigid(T, tol=1e-6):
        raise ValueError("write_itk_tfm expects a rigid 4x4 transform")
    F = frames.invert(T)
    params = [*F[:3, :3].reshape(-1), *F[:3, 3]]
    lines = ["#Insight Transform File V1.0"]
    if description:
        lines.append(f"# {description}")
    lines += [
        "#Transform 0",
        "Transform: AffineTransform_double_3_3",
        "Parameters: " + " ".join(repr(float(x)) for x in params),
        "FixedParameters: 0 0 0",
    ]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return Path(path)


def read_itk_tfm(path: str | Path) -> np.ndarray:
    """Read an ITK affine/rigid text transform and return the point-mapping 4x4 (LPS mm).

    Inverse of :func:`write_itk_tfm`: returns ``a_from_b`` when the file holds the
    resampling transform ``b_from_a``. Handles a non-zero centre of rotation.
    """
    path = Path(path)
    if not path.is_file():
        raise CtendoError("file not found", path)
    params = fixed = None
    kind = None
    for line in path.read_text().splitlines():
        if line.startswith("Transform:"):
            kind = line.split(":", 1)[1].strip()
        elif line.startswith("Parameters:"):
            params = np.array(line.split(":", 1)[1].split(), dtype=float)
        elif line.startswith("FixedParameters:"):
            fixed = np.array(line.split(":", 1)[1].split(), dtype=float)
    if kind is None or params is None:
        raise CtendoError("not an ITK text transform (no Transform/Parameters lines)", path)
    if kind not in ("AffineTransform_double_3_3", "MatrixOffsetTransformBase_double_3_3") \
            or params.size != 12:
        raise CtendoError(f"transform type {kind} with {params.size} parameters not supported",
                          path)
    R = params[:9].reshape(3, 3)
    t = params[9:]
    c = fixed if fixed is not None and fixed.size == 3 else np.zeros(3)
    resample = frames.make_transform(R, t + c - R @ c)
    return np.linalg.inv(resample)
